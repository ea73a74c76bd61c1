"""Build the stages from settings: a performer's chain, its segmenter, the sinks.

Used by `cli.py` (which reads the config file) and by the benches; library code never sees YAML. Every
mismatch between the settings and the model (rate, boundary shifts) is a `ConfigError` naming the key.
"""

from __future__ import annotations

import sys
from pathlib import Path

from livelaban.config import Config
from livelaban.errors import ConfigError
from livelaban.events import Boundary, Segment, Status
from livelaban.frame import StreamInfo


def load_model(cfg: Config):
    from livelaban.effort import EffortModel

    model = EffortModel.load(cfg.model.path or None, threads=cfg.model.threads)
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
    from livelaban.features import FeatureStream
    from livelaban.peaks import make_pickers
    from livelaban.scorer import IncrementalScorer
    from livelaban.segmenter import Segmenter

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
    from livelaban.markers import MarkerMap
    from livelaban.normalize import Normalizer
    from livelaban.pipeline import Chain
    from livelaban.resample import Resampler

    def make_chain(info: StreamInfo) -> Chain:
        mm = MarkerMap.from_names(
            info.marker_names, preset=cfg.markers.preset, side=cfg.markers.side, overrides=cfg.markers.map or None
        )
        source_rate = info.rate_hz if info.rate_hz > 0 else cfg.resample.rate_hz
        rs = Resampler(source_rate_hz=source_rate, rate_hz=cfg.resample.rate_hz, max_gap_s=cfg.resample.max_gap_s)
        up = info.up_axis if cfg.normalize.up_axis == "auto" else cfg.normalize.up_axis
        nm = Normalizer(up_axis=up, scale_frames=cfg.normalize.scale_frames, mirror=mm.mirrored)
        seg = build_segmenter(cfg, model, performer=info.performer, keep_trace=keep_trace)
        return Chain(info, mm, rs, nm, seg)

    return make_chain


def resolve_url(url: str, base: Path | None) -> str:
    """A relative replay path that does not exist here is taken relative to the config file's folder."""
    if base is None or not url.startswith("replay:"):
        return url
    rest = url[len("replay:"):]
    path, sep, query = rest.partition("?")
    if path and not Path(path).is_absolute() and not Path(path).exists() and (base / path).exists():
        return f"replay:{base / path}{sep}{query}"
    return url


class PrintSink:
    """Events as text lines on a stream (stdout by default), status ignored (the CLI prints it to stderr)."""

    def __init__(self, stream=None, *, rate_hz: float = 30.0) -> None:
        self.stream = stream if stream is not None else sys.stdout
        self.rate_hz = rate_hz

    def send(self, event) -> None:
        if isinstance(event, Boundary):
            late = event.lag / self.rate_hz
            line = (
                f"boundary {event.status:<11} performer {event.performer}  frame {event.frame:6d}  "
                f"t {event.t_s:8.2f} s  strength {event.strength:7.2f}  decided at {event.decided_at} "
                f"(+{late:.2f} s)"
            )
        elif isinstance(event, Segment):
            eff = " ".join(f"{v:+.2f}" for v in event.effort)
            line = (
                f"segment  performer {event.performer}  frames {event.start}-{event.end}  "
                f"t {event.t_start_s:.2f}-{event.t_end_s:.2f} s  effort (space time weight flow) {eff}"
            )
        elif isinstance(event, Status):
            return
        else:
            line = repr(event)
        print(line, file=self.stream, flush=True)

    def close(self) -> None:
        pass


def status_line(st: Status) -> str:
    return (
        f"status: {st.fps:5.1f} fps  frames {st.frames}  dropped {st.dropped}  malformed {st.malformed}  "
        f"skipped {st.skipped}  latency p99 {st.latency_ms:.2f} ms  performers {st.performers}"
    )
