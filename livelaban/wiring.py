"""Build the stages from settings: a performer's chain, its segmenter, the sinks.

Used by `cli.py` (which reads the config file) and by the benches; library code never sees YAML. Every
mismatch between the settings and the model (rate, boundary shifts) is a `ConfigError` naming the key.
"""

from __future__ import annotations

from pathlib import Path

from livelaban.capture.frame import StreamInfo
from livelaban.config import Config
from livelaban.errors import ConfigError


def load_model(cfg: Config, data: bytes | None = None, *, source: str = "<bytes>"):
    """The Effort model that `cfg` names (model.path, else the shipped one), or the model serialised in
    `data` (a batch worker's copy of the bytes its parent read), checked against the settings."""
    from livelaban.effort.model import EffortModel

    if data is None:
        model = EffortModel.load(cfg.model.path or None, threads=cfg.model.threads)
    else:
        model = EffortModel(data, threads=cfg.model.threads, source=source)
    if abs(model.rate_hz - cfg.resample.rate_hz) > 1e-9:
        raise ConfigError(
            f"resample.rate_hz: {cfg.resample.rate_hz:g} Hz, but the model {model.source} was trained at "
            f"{model.rate_hz:g} Hz"
        )
    shift = int(abs(model.shifts).max())
    if shift != cfg.scorer.max_shift:
        raise ConfigError(
            f"scorer.max_shift: {cfg.scorer.max_shift}, but the model {model.source} has boundary variants "
            f"of ±{shift} frames"
        )
    return model


def build_segmenter(cfg: Config, model, *, performer: str = "0", keep_trace: bool = False):
    from livelaban.effort.features import FeatureStream
    from livelaban.segment.peaks import make_pickers
    from livelaban.segment.scorer import IncrementalScorer
    from livelaban.segment.segmenter import Segmenter

    sc = cfg.scorer
    scorer = IncrementalScorer(
        model=model, min_len=sc.min_len, max_len=sc.max_len, vote=sc.vote, confidence=sc.confidence
    )
    features = FeatureStream(
        select=model.feature_index,
        min_len=scorer.feature_min_len,
        max_len=scorer.feature_max_len,
        fps=cfg.resample.rate_hz,
    )
    picker, provisional = make_pickers(cfg.peaks)
    return Segmenter(
        features=features,
        scorer=scorer,
        picker=picker,
        provisional_picker=provisional,
        rate_hz=cfg.resample.rate_hz,
        performer=performer,
        keep_trace=keep_trace,
        start_weight=sc.start_weight,
    )


def chain_factory(cfg: Config, model, *, keep_trace: bool = False):
    """`make_chain(info)` for `Pipeline`: marker map, resampler, normaliser and segmenter of one performer."""
    from livelaban.capture.markers import MarkerMap
    from livelaban.capture.normalize import Normalizer
    from livelaban.capture.resample import Resampler
    from livelaban.pipeline import Chain

    def make_chain(info: StreamInfo) -> Chain:
        mm = MarkerMap.from_names(
            info.marker_names, preset=cfg.markers.preset, side=cfg.markers.side, overrides=cfg.markers.map or None
        )
        source_rate = info.rate_hz if info.rate_hz > 0 else cfg.resample.rate_hz
        rs = Resampler(source_rate_hz=source_rate, rate_hz=cfg.resample.rate_hz, max_gap_s=cfg.resample.max_gap_s)
        up = info.up_axis if cfg.normalize.up_axis == "auto" else cfg.normalize.up_axis
        nm = Normalizer(up_axis=up, scale_frames=cfg.normalize.scale_frames, mirror=mm.mirrored)
        seg = build_segmenter(cfg, model, performer=info.performer, keep_trace=keep_trace)
        chain = Chain(info, mm, rs, nm, seg)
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


def model_points(rec, cfg: Config, *, side: str | None = None):
    """A whole `Recording`'s normalised model frames `[n, 5, 3]` at `resample.rate_hz`, through the offline
    references of the chain's marker map, resampler and normaliser (equal to the live stages); `side`
    overrides `markers.side` (the arm)."""
    import numpy as np

    from livelaban.capture.markers import MarkerMap
    from livelaban.capture.normalize import normalize_offline
    from livelaban.capture.resample import resample_offline

    mm = MarkerMap.from_names(rec.marker_names, preset=cfg.markers.preset, side=side or cfg.markers.side,
                              overrides=cfg.markers.map or None)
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
