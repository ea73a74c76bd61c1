"""Build the stages from settings: a performer's chain, its segmenter, the sinks.

Used by `cli.py` (which reads the config file) and by the benches; library code never sees YAML. Every
mismatch between the settings and the model (rate, boundary shifts) is a `ConfigError` naming the key.
"""

from __future__ import annotations

from pathlib import Path

from livelaban.capture.frame import StreamInfo
from livelaban.config import Config
from livelaban.errors import ConfigError


def load_model(cfg: Config, data: bytes | None = None, *, source: str = "<bytes>", limb: str = "arm"):
    """The Effort model of a limb kind that `cfg` names (model.path for arms, model.leg_path for legs, else the
    one shipped for model.mode and the kind), or the model serialised in `data` (a batch worker's copy of the
    bytes its parent read), checked against the settings; a model trained for the other kind is refused.

    model.mode must be the model's: an ensemble's boundary variants must be scorer.max_shift's; a distilled
    model has one variant, (0, 0), and the scorer takes its max_shift (0) from it (docs/decisions.md 33)."""
    from livelaban.effort.model import EffortModel

    if data is None:
        model = EffortModel.load(model_path(cfg, limb) or None, threads=cfg.model.threads, mode=cfg.model.mode,
                                 limb=limb)
    else:
        model = EffortModel(data, threads=cfg.model.threads, source=source)
    kind = "arm" if limb == "rating" else limb  # the rating model rates arms
    if model.limb != kind:
        key = {"leg": "model.leg_path", "rating": "model.rating_path"}.get(limb, "model.path")
        raise ConfigError(f"{key}: the model {model.source} was trained for {model.limb}s, not {kind}s")
    if abs(model.rate_hz - cfg.resample.rate_hz) > 1e-9:
        raise ConfigError(
            f"resample.rate_hz: {cfg.resample.rate_hz:g} Hz, but the model {model.source} was trained at "
            f"{model.rate_hz:g} Hz"
        )
    if limb == "rating":  # its boundary variants are checked against the vote model's (segment.rater.Rater.of)
        return model
    if model.mode != cfg.model.mode:
        hint = "livelaban distill --model PATH makes one" if cfg.model.mode == "distilled" else "set model.mode: distilled"
        raise ConfigError(
            f"model.mode: {cfg.model.mode}, but the model {model.source} is {model.mode} "
            f"({model.n_variants} boundary variant{'s' if model.n_variants != 1 else ''}); {hint}"
        )
    shift = int(abs(model.shifts).max())
    if model.mode == "distilled":
        if model.shifts.tolist() != [[0, 0]]:
            raise ConfigError(f"model.mode: distilled, but the model {model.source} has shifts "
                              f"{model.shifts.tolist()} (a distilled model has one variant, (0, 0))")
    elif shift != cfg.scorer.max_shift:
        raise ConfigError(
            f"scorer.max_shift: {cfg.scorer.max_shift}, but the model {model.source} has boundary variants "
            f"of ±{shift} frames"
        )
    return model


def model_path(cfg: Config, kind: str) -> str:
    """The model file the settings name for a kind ("arm", "leg", "rating"); "" for the shipped one."""
    return {"leg": cfg.model.leg_path, "rating": cfg.model.rating_path}.get(kind, cfg.model.path)


def rating_kind(cfg: Config, kind: str) -> str:
    """The model that rates a limb kind's Effort: "rating" for arms when model.rating is separate, else the
    kind's own (its vote model)."""
    return "rating" if kind == "arm" and cfg.model.rating == "separate" else kind


def model_kinds(cfg: Config) -> list[str]:
    """The models the settings need: the limb kinds `markers.limbs` names, arm first, then "rating" (the arms'
    rating model) when arms are watched and model.rating is separate."""
    from livelaban.capture.limbs import split_limb

    kinds = {split_limb(limb)[1] for limb in cfg.markers.limbs}
    out: list[str] = [k for k in ("arm", "leg") if k in kinds]
    return out + ["rating"] if "arm" in kinds and cfg.model.rating == "separate" else out


def load_models(cfg: Config, data: dict | None = None) -> dict:
    """`load_model` for each limb kind `markers.limbs` names: kind → model (`data`: kind → (bytes, source))."""
    if data is None:
        return {kind: load_model(cfg, limb=kind) for kind in model_kinds(cfg)}
    return {kind: load_model(cfg, blob, source=src, limb=kind) for kind, (blob, src) in data.items()}


def as_models(model) -> dict:
    """The models per limb kind: a mapping kind → model as given, or one model taken as the arm's."""
    return dict(model) if isinstance(model, dict) else {"arm": model}


def _voter(cfg: Config, model, limb: str, rating_model=None):
    """A limb's voter, its scorer with `model` and with a `rating_model` its rater, and the features its rows
    hold (the vote model's, then those of the rating model that the vote model does not read)."""
    from livelaban.segment.rater import Rater, shared_selection
    from livelaban.segment.scorer import IncrementalScorer
    from livelaban.segment.segmenter import Voter

    sc = cfg.scorer
    scorer = IncrementalScorer(
        model=model, min_len=sc.min_len, max_len=sc.max_len, vote=sc.vote, confidence=sc.confidence
    )
    select, rater = model.feature_index, None
    if rating_model is not None:
        select, columns = shared_selection(model.feature_index, rating_model.feature_index)
        rater = Rater.of(IncrementalScorer(model=rating_model, min_len=sc.min_len, max_len=sc.max_len),
                         scorer, columns, len(model.feature_index))
    return Voter(limb, scorer, cfg.markers.weight(limb), sc.min_extent, rater), select


def build_segmenter(cfg: Config, model, *, performer: str = "0", keep_trace: bool = False,
                    limbs: tuple[str, ...] = ("right_arm",)):
    """The segmenter of one performer: a voter per limb in `limbs`, each with its kind's model of `model`
    (`as_models`), and the arms with the rating model when `model` has one ("rating"); one feature stream
    computes every limb's features."""
    from livelaban.capture.limbs import split_limb
    from livelaban.effort.features import FeatureStream
    from livelaban.segment.peaks import make_pickers
    from livelaban.segment.segmenter import Segmenter

    models = as_models(model)
    voters, selects = zip(*(_voter(cfg, models[kind], limb, models.get("rating") if kind == "arm" else None)
                            for limb, kind in ((limb, split_limb(limb)[1]) for limb in limbs)))
    first = voters[0].scorer
    features = FeatureStream(select=list(selects), min_len=first.feature_min_len, max_len=first.feature_max_len,
                             fps=cfg.resample.rate_hz)
    picker, provisional = make_pickers(cfg.peaks)
    return Segmenter(
        voters=voters,
        features=features,
        picker=picker,
        provisional_picker=provisional,
        rate_hz=cfg.resample.rate_hz,
        performer=performer,
        keep_trace=keep_trace,
        start_weight=cfg.scorer.start_weight,
    )


def watched_limbs(cfg: Config, names, model, *, performer: str = "0"):
    """The marker maps of the limbs `markers.limbs` asks for that the stream names and a model rates, and
    one line for the log when that is fewer than asked (or None)."""
    from livelaban.capture.limbs import map_limbs, split_limb

    models = as_models(model)
    asked = [limb for limb in cfg.markers.limbs if split_limb(limb)[1] in models]
    unrated = [limb for limb in cfg.markers.limbs if limb not in asked]
    if not asked:
        raise ConfigError(f"markers.limbs: {cfg.markers.limbs}, but there is a model only for "
                          f"{', '.join(sorted(k for k in models if k != 'rating'))} limbs")
    maps, missing = map_limbs(names, limbs=asked, preset=cfg.markers.preset, side=cfg.markers.side,
                              overrides=cfg.markers.map or None)
    note = None
    if missing or unrated:
        parts = [f"watching {', '.join(m.limb for m in maps)}"]
        if missing:
            parts.append(f"the stream has no {', '.join(missing)}")
        if unrated:
            parts.append(f"no model for {', '.join(unrated)}")
        note = f"performer {performer!r}: fewer voters: " + "; ".join(parts)
    return maps, note


def chain_factory(cfg: Config, model, *, keep_trace: bool = False):
    """`make_chain(info)` for `Pipeline`: the limbs' marker maps, resamplers and normalisers, and the segmenter
    of one performer; `model` is one model (the arm's) or a mapping limb kind → model (`as_models`)."""
    from livelaban.capture.limbs import Limb, LimbStreams
    from livelaban.capture.normalize import Normalizer
    from livelaban.capture.resample import Resampler
    from livelaban.pipeline import Chain

    def make_chain(info: StreamInfo) -> Chain:
        maps, note = watched_limbs(cfg, info.marker_names, model, performer=info.performer)
        source_rate = info.rate_hz if info.rate_hz > 0 else cfg.resample.rate_hz
        up = info.up_axis if cfg.normalize.up_axis == "auto" else cfg.normalize.up_axis
        limbs = LimbStreams([
            Limb(mm, Resampler(source_rate_hz=source_rate, rate_hz=cfg.resample.rate_hz,
                               max_gap_s=cfg.resample.max_gap_s),
                 Normalizer(up_axis=up, scale_frames=cfg.normalize.scale_frames, mirror=mm.mirrored))
            for mm in maps
        ])
        seg = build_segmenter(cfg, model, performer=info.performer, keep_trace=keep_trace, limbs=limbs.names)
        chain = Chain(info, limbs, seg, notes=[note] if note else [])
        if cfg.phrases.enabled:
            chain.phrases, chain.cloud, chain.body = build_phrase_level(cfg, up, performer=info.performer)
        return chain

    return make_chain


def build_phrase_level(cfg: Config, up_axis: str, *, performer: str = "0"):
    """The phrase level of one performer from `phrases:`: (picker, cloud sampler, whole-body descriptor)."""
    from livelaban.segment.phrases import PhrasePicker, PhraseSettings
    from livelaban.segment.wholebody import BodyDescriptor, CloudSampler

    ph = cfg.phrases
    settings = PhraseSettings(window=ph.window, threshold=ph.threshold, radius=ph.radius, min_gap=ph.min_gap,
                              snap=ph.snap)
    rate = cfg.resample.rate_hz
    return (PhrasePicker(settings, rate_hz=rate, performer=performer),
            CloudSampler(rate_hz=rate),
            BodyDescriptor(up_axis=up_axis, rate_hz=rate, scale_frames=ph.scale_frames))


def source_url(source: str, *, speed0: bool) -> str:
    """A driver URL as given, or a file path turned into a replay URL (as fast as possible for offline work)."""
    from livelaban.drivers.base import installed_drivers

    scheme = source.split(":", 1)[0].lower() if ":" in source else ""
    if scheme in installed_drivers():
        return source
    return f"replay:{source}?speed=0" if speed0 else f"replay:{source}"


def run_offline(url: str, cfg: Config, model, *, keep_trace: bool = False):
    """Run the stream at `url` through the whole pipeline as fast as it goes, no sinks; return (pipeline,
    events). Strict: a performer whose markers fit no preset ends the run with that error."""
    from livelaban.drivers.base import open_driver
    from livelaban.pipeline import Pipeline

    with open_driver(url) as driver:
        pipe = Pipeline(driver, chain_factory(cfg, model, keep_trace=keep_trace), [], status_interval_s=1e9,
                        strict=True)
        events = list(pipe.run())
    return pipe, events


def model_points(rec, cfg: Config, *, side: str | None = None, kind: str = "arm"):
    """A whole `Recording`'s normalised model frames `[n, 5, 3]` of one limb at `resample.rate_hz`, through the
    offline references of the chain's marker map, resampler and normaliser (equal to the live stages); `side`
    overrides `markers.side`, `kind` is "arm" or "leg"."""
    import numpy as np

    from livelaban.capture.limbs import limb_overrides
    from livelaban.capture.markers import MarkerMap
    from livelaban.capture.normalize import normalize_offline
    from livelaban.capture.resample import resample_offline

    limb_side = side or cfg.markers.side
    overrides = limb_overrides(cfg.markers.map, f"{limb_side}_{kind}", side=cfg.markers.side)
    mm = MarkerMap.from_names(rec.marker_names, preset=cfg.markers.preset, side=limb_side, kind=kind,
                              overrides=overrides or None)
    times = np.array([rec.time_of(k) for k in range(rec.n_frames)])
    source_rate = rec.rate_hz if rec.rate_hz > 0 else None
    pts = resample_offline(times, mm.apply_all(rec.positions), rate_hz=cfg.resample.rate_hz,
                           max_gap_s=cfg.resample.max_gap_s, source_rate_hz=source_rate)
    up = rec.up_axis if cfg.normalize.up_axis == "auto" else cfg.normalize.up_axis
    return normalize_offline(pts, up_axis=up, scale_frames=cfg.normalize.scale_frames, mirror=mm.mirrored)


def resolve_url(url: str, base: Path | None) -> str:
    """A relative replay path that does not exist here is taken relative to the config file's folder."""
    if base is None or not url.startswith("replay:"):
        return url
    rest = url[len("replay:"):]
    path, sep, query = rest.partition("?")
    if path and not Path(path).is_absolute() and not Path(path).exists() and (base / path).exists():
        return f"replay:{base / path}{sep}{query}"
    return url
