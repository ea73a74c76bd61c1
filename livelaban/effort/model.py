"""The Effort model at run time: one onnxruntime session rating all factors x all boundary variants at once.

The graph of the shipped model (format ``livelaban-effort-ensemble/3``, layout "hidden") has two independent
halves. `prepare` maps feature rows [M, F] to every variant net's first-layer pre-activations [M, N, H]
(standardisation, PCA and the first layer of all N variant nets of all factors; done once per row, as the
row enters the scorer's cache), and `rate_prepared` finishes the nets on gathered pre-activations [B, N, H]:
for segment b, variant k's slice of the row of variant k. `rate(X [B, N, F])` does both. Older files still
load: format 2 ("projected": `prepare` gives the projected rows [M, P], shared by all variants, and
`rate_prepared` takes them gathered as [B, N, P]) and format 1 (one input X [B, N, F]: `prepare` is the
identity). `per_variant` tells which kind of prepared row a model gives.

Examples:
    >>> import numpy as np
    >>> from livelaban.effort.model import EffortModel
    >>> model = EffortModel.load()  # the model shipped in livelaban/models/effort.onnx
    >>> x = np.zeros((81, model.n_variants, len(model.feature_index)), np.float32)
    >>> model.rate(x).shape
    (81, 4, 3)
    >>> g = model.prepare(x[0])  # the 121 feature rows of one segment's variants, prepared
    >>> if model.per_variant:     # format 3: variant k reads slice k of its row
    ...     g = g[np.arange(model.n_variants), np.arange(model.n_variants)]
    >>> bool(np.allclose(model.rate_prepared(np.stack([g] * 81)), model.rate(x), atol=1e-4))
    True
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np

from livelaban.config import ModelConfig  # the one source of the defaults
from livelaban.errors import ModelError
from livelaban.output.events import FACTORS

CLASSES = ("indulging", "neutral", "condensing")
FORMAT_V1 = "livelaban-effort-ensemble/1"  # one input X [B, N, F] -> S
FORMAT_V2 = "livelaban-effort-ensemble/2"  # X [M, F] -> Z [M, P] and ZG [B, N, P] -> S
FORMAT_V3 = "livelaban-effort-ensemble/3"  # X [M, F] -> A [M, N, H] and AG [B, N, H] -> S
FORMATS = (FORMAT_V1, FORMAT_V2, FORMAT_V3)
_HALVES = {FORMAT_V2: ("Z", "ZG"), FORMAT_V3: ("A", "AG")}  # (first half's output, second half's input)
SHIPPED = {"ensemble": "effort.onnx", "distilled": "effort-distilled.onnx"}  # model.mode -> file in livelaban/models


RATING = "effort-rating.onnx"  # the arms' rating model (livelaban/segment/rater.py), the same in either mode


def shipped_name(mode: str, limb: str = "arm") -> str:
    """The file in livelaban/models shipped for `mode` and the limb kind: effort.onnx, effort-leg.onnx,
    effort-distilled.onnx, effort-leg-distilled.onnx; for "rating" (the arms' rating model) effort-rating.onnx."""
    if mode not in SHIPPED:
        raise ModelError(f"mode must be one of {list(SHIPPED)}, got {mode!r}")
    if limb == "rating":
        return RATING
    if limb not in ("arm", "leg"):
        raise ModelError(f"limb must be 'arm', 'leg' or 'rating', got {limb!r}")
    return SHIPPED[mode] if limb == "arm" else SHIPPED[mode].replace("effort", "effort-leg", 1)
_REQUIRED_META = ("format", "feature_names", "feature_index", "shifts", "rate_hz", "seed", "version", "factors", "classes")


def _session(data: bytes, threads: int):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")  # idle between 33 ms frames
    so.add_session_config_entry("session.inter_op.allow_spinning", "0")
    # No "session.set_denormal_as_zero": it sets the CPU's flush-to-zero flags for the whole process, which
    # changes every other float computation in the loop (and broke hypothesis's float strategies in tests).
    so.log_severity_level = 3
    return ort.InferenceSession(data, so, providers=["CPUExecutionProvider"])


class EffortModel:
    """The 4-factor x N-variant Effort ensemble; `rate(X [B, N, F]) -> [B, 4, 3]` summed over the variants.

    `prepare(rows [M, F])` and `rate_prepared(G [B, N, K]) -> [B, 4, 3]` split `rate` in two, so that a
    caller prepares each feature row once and gathers prepared rows: with `per_variant` (format 3) a
    prepared row is [N, K] and variant k of a segment reads slice k of its row; otherwise it is [K], shared.

    Attributes:
        feature_names: the F input features' names, in column order.
        feature_index: [F] int indices of those features in `livelaban.effort.features.feature_names()`.
        shifts: [N, 2] int boundary shifts (ds, de); variant k rates [s + ds_k, e + de_k].
        n_variants: N.
        per_variant: whether a prepared row holds one slice per variant (format 3).
        n_prepared: K, the width of a prepared row's (slice): sum H (format 3), sum P (2) or F (1).
        n_hidden: sum H, the hidden units of the four factors' nets (format 3; None before).
        format: the metadata's format, one of `FORMATS`.
        rate_hz: the model rate the features must be computed at.
        meta: every metadata entry, decoded from JSON.
    """

    def __init__(self, data: bytes, *, threads: int = ModelConfig.threads, source: str = "<bytes>") -> None:
        if not isinstance(threads, int) or isinstance(threads, bool) or threads < 1:
            raise ModelError(f"threads must be an int >= 1, got {threads!r}")
        self.threads = threads
        self.source = source
        self._data = data  # kept for pickling: a session cannot be pickled, its bytes can
        try:
            self._sess = _session(data, threads)
        except Exception as exc:  # onnxruntime raises its own types for a corrupt file
            raise ModelError(f"{source}: not a loadable ONNX model: {exc}") from None
        self.meta = self._read_meta()
        self.format = self.meta["format"]
        if self.format not in FORMATS:
            raise ModelError(f"{self.source}: format {self.format!r} is not one of {list(FORMATS)} (retrain: livelaban train)")
        self._check_io()
        self._check_features()

    def __reduce__(self):
        """Pickled as its ONNX bytes (process pools, Ray's object store, stage snapshots); a new session on load."""
        return (_from_pickle, (self._data, self.threads, self.source))

    @staticmethod
    def read_bytes(path: str | Path | None = None, *, mode: str = ModelConfig.mode,
                   limb: str = "arm") -> tuple[bytes, str]:
        """The serialised model at `path` (when None, the one shipped for `mode` and the `limb` kind, "arm" or
        "leg": `shipped_name`) and the name `load` gives it."""
        if path is None or str(path) == "":
            name = shipped_name(mode, limb)
            ref = resources.files("livelaban") / "models" / name
            source = f"livelaban/models/{name} (shipped)"
            try:
                return ref.read_bytes(), source
            except OSError as exc:
                raise ModelError(f"the shipped model {source} is missing: {exc.strerror}") from None
        try:
            return Path(path).read_bytes(), str(path)
        except OSError as exc:
            raise ModelError(f"cannot read model {str(path)!r}: {exc.strerror}") from None

    @classmethod
    def load(cls, path: str | Path | None = None, *, threads: int = ModelConfig.threads,
             mode: str = ModelConfig.mode, limb: str = "arm") -> EffortModel:
        """Load the model at `path`, or when None the shipped `livelaban/models/effort.onnx` (`mode` "ensemble")
        or `effort-distilled.onnx` ("distilled")."""
        data, source = cls.read_bytes(path, mode=mode, limb=limb)
        return cls(data, threads=threads, source=source)

    @classmethod
    def from_bytes(cls, data: bytes, *, threads: int = ModelConfig.threads) -> EffortModel:
        """Load a model from its serialised bytes (for example `train.export.tiny_ensemble(...)`)."""
        return cls(data, threads=threads, source="<bytes>")

    def _read_meta(self) -> dict:
        raw = self._sess.get_modelmeta().custom_metadata_map
        missing = [k for k in _REQUIRED_META if k not in raw]
        if missing:
            raise ModelError(f"{self.source}: metadata lacks {missing} (not a livelaban Effort model?)")
        meta = {}
        for key, value in raw.items():
            try:
                meta[key] = json.loads(value)
            except json.JSONDecodeError:
                raise ModelError(f"{self.source}: metadata {key!r} is not JSON: {value[:60]!r}") from None
        if tuple(meta["factors"]) != FACTORS or tuple(meta["classes"]) != CLASSES:
            raise ModelError(
                f"{self.source}: factors {meta['factors']!r} / classes {meta['classes']!r}, "
                f"expected {list(FACTORS)} / {list(CLASSES)}"
            )
        try:
            self.feature_names = [str(n) for n in meta["feature_names"]]
            self.feature_index = np.asarray(meta["feature_index"], dtype=np.int64)
            self.shifts = np.asarray(meta["shifts"], dtype=np.int64).reshape(-1, 2)
            self.rate_hz = float(meta["rate_hz"])
        except (TypeError, ValueError) as exc:
            raise ModelError(f"{self.source}: malformed metadata: {exc}") from None
        self.n_variants = len(self.shifts)
        if self.feature_index.shape != (len(self.feature_names),):
            raise ModelError(
                f"{self.source}: {len(self.feature_names)} feature names but feature_index of "
                f"shape {self.feature_index.shape}"
            )
        return meta

    def _check_io(self) -> None:
        ins, outs = self._sess.get_inputs(), self._sess.get_outputs()
        n_var, n_feat, g = self.n_variants, len(self.feature_names), len(FACTORS)
        got_in = [(i.name, i.type, i.shape) for i in ins]
        got_out = [(o.name, o.type, o.shape) for o in outs]
        if self.format == FORMAT_V1:
            if len(ins) != 1 or ins[0].name != "X" or ins[0].type != "tensor(float)" or len(ins[0].shape) != 3 or ins[0].shape[1:] != [n_var, n_feat]:
                raise ModelError(f"{self.source}: inputs {got_in}, expected one float X [B, {n_var}, {n_feat}] ({self.format})")
            if len(outs) != 1 or outs[0].name != "S" or len(outs[0].shape) != 3 or outs[0].shape[1:] != [g, 3]:
                raise ModelError(f"{self.source}: outputs {got_out}, expected S [B, {g}, 3] ({self.format})")
            self.per_variant, self.n_prepared, self.n_hidden = False, n_feat, None
            return
        first, second = _HALVES[self.format]
        self.per_variant = self.format == FORMAT_V3
        by_in, by_out = {i.name: i for i in ins}, {o.name: o for o in outs}
        ok = len(ins) == 2 and len(outs) == 2 and {"X", second} == set(by_in) and {first, "S"} == set(by_out)
        if ok:
            x, g_in, a, sc = by_in["X"], by_in[second], by_out[first], by_out["S"]
            want_rank = 3 if self.per_variant else 2
            k = a.shape[-1] if len(a.shape) == want_rank else None
            ok = (
                isinstance(k, int) and k >= 1
                and (not self.per_variant or a.shape[1] == n_var)
                and all(t.type == "tensor(float)" for t in (x, g_in, a, sc))
                and len(x.shape) == 2 and x.shape[1] == n_feat
                and len(g_in.shape) == 3 and g_in.shape[1:] == [n_var, k]
                and len(sc.shape) == 3 and sc.shape[1:] == [g, 3]
            )
        if not ok:
            row = f"[M, {n_var}, K]" if self.per_variant else "[M, K]"
            raise ModelError(
                f"{self.source}: inputs {got_in}, outputs {got_out}; expected X [M, {n_feat}] -> {first} {row} and "
                f"{second} [B, {n_var}, K] -> S [B, {g}, 3] ({self.format})"
            )
        self.n_prepared = int(k)  # type: ignore[arg-type]  # k is an int >= 1 when ok
        self.n_hidden = self.n_prepared if self.per_variant else None
        self._first, self._second = first, second
        self._no_x = np.zeros((0, n_feat), np.float32)  # the unused input of each half: zero rows, no work
        self._no_g = np.zeros((0, n_var, self.n_prepared), np.float32)
        self._bound: dict = {}  # (output address, shape) -> (IO binding, its input buffer), `_binding`
        self._inputs: dict = {}  # rows M -> the input buffer [M, F] the bindings read

    def _check_features(self) -> None:
        from livelaban.effort.features import feature_names

        names = feature_names()
        idx = self.feature_index
        if idx.size and (idx.min() < 0 or idx.max() >= len(names)):
            raise ModelError(f"{self.source}: feature_index outside 0..{len(names) - 1}")
        for col, (i, name) in enumerate(zip(idx, self.feature_names)):
            if names[i] != name:
                raise ModelError(
                    f"{self.source}: input column {col} is feature {name!r} in the model but feature {i} "
                    f"is {names[i]!r} in livelaban.effort.features (model built for other features?)"
                )

    def rate(self, x: np.ndarray) -> np.ndarray:
        """Summed ratings [B, 4, 3] float32 of the B segments whose variants' features are `x` [B, N, F].

        The compatibility path for callers that hold gathered feature rows; the scorer uses `prepare` and
        `rate_prepared`, which for a format-3 model is N times less work.
        """
        if x.dtype != np.float32 or x.ndim != 3 or x.shape[1:] != (self.n_variants, len(self.feature_names)):
            raise ModelError(
                f"rate() wants float32 [B, {self.n_variants}, {len(self.feature_names)}], "
                f"got {x.dtype} {x.shape}"
            )
        if self.format == FORMAT_V1:
            return self._sess.run(["S"], {"X": np.ascontiguousarray(x)})[0]
        b, n = x.shape[:2]
        if not self.per_variant:
            return self.rate_prepared(self.prepare(x.reshape(b * n, x.shape[2])).reshape(b, n, self.n_prepared))
        # Row (b, k) is read by variant k only: N times the first layer the scorer pays (it prepares each
        # row once for the many segments that read it); a few segments at a time bound the memory.
        k = np.arange(n)
        parts = []
        for lo in range(0, b, 8):
            chunk = x[lo : lo + 8]
            prepared = self.prepare(chunk.reshape(-1, x.shape[2])).reshape(len(chunk), n, n, self.n_prepared)
            parts.append(prepared[:, k, k])
        g = np.concatenate(parts) if parts else np.zeros((0, n, self.n_prepared), np.float32)
        return self.rate_prepared(g)

    def prepare(self, rows: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Prepared rows of feature rows [M, F]: [M, N, K] when `per_variant`, else [M, K]; float32.

        With `out` (a C-contiguous float32 array of that shape) onnxruntime writes into it and it is returned:
        the scorer's cache slot, saving a copy of the frame's prepared rows.
        """
        if rows.dtype != np.float32 or rows.ndim != 2 or rows.shape[1] != len(self.feature_names):
            raise ModelError(f"prepare() wants float32 [M, {len(self.feature_names)}], got {rows.dtype} {rows.shape}")
        if self.format == FORMAT_V1:
            if out is None:
                return rows
            out[...] = rows
            return out
        rows = np.ascontiguousarray(rows)
        if out is None:
            return self._sess.run([self._first], {"X": rows, self._second: self._no_g})[0]
        shape = (len(rows), self.n_variants, self.n_prepared) if self.per_variant else (len(rows), self.n_prepared)
        if out.dtype != np.float32 or out.shape != shape or not out.flags.c_contiguous:
            raise ModelError(f"prepare(out=) wants a C-contiguous float32 {list(shape)}, got {out.dtype} {out.shape}")
        io, x = self._binding(out, shape)
        np.copyto(x, rows)
        self._sess.run_with_iobinding(io)
        return out

    _BINDINGS = 64  # bound outputs kept (a scorer's cache slots, per scorer that shares the model)

    def _binding(self, out: np.ndarray, shape: tuple[int, ...]):
        """The IO binding that writes into `out` (kept per output address and shape: building a binding costs
        more than the model's first layer on a frame's rows), and the input buffer it reads [M, F]."""
        key = (out.ctypes.data, shape)
        bound = self._bound.get(key)
        if bound is None:
            x = self._inputs.get(shape[0])
            if x is None:
                x = self._inputs[shape[0]] = np.zeros((shape[0], len(self.feature_names)), np.float32)
            if len(self._bound) >= self._BINDINGS:
                self._bound.clear()
            io = self._sess.io_binding()
            io.bind_cpu_input("X", x)
            io.bind_cpu_input(self._second, self._no_g)
            io.bind_output(self._first, "cpu", 0, np.float32, list(shape), out.ctypes.data)
            bound = self._bound[key] = (io, x)
        return bound

    def rate_prepared(self, g: np.ndarray) -> np.ndarray:
        """Summed ratings [B, 4, 3] float32 from the gathered prepared rows `g` [B, N, K] of B segments."""
        if g.dtype != np.float32 or g.ndim != 3 or g.shape[1:] != (self.n_variants, self.n_prepared):
            raise ModelError(
                f"rate_prepared() wants float32 [B, {self.n_variants}, {self.n_prepared}], got {g.dtype} {g.shape}"
            )
        if self.format == FORMAT_V1:
            return self._sess.run(["S"], {"X": np.ascontiguousarray(g)})[0]
        return self._sess.run(["S"], {self._second: np.ascontiguousarray(g), "X": self._no_x})[0]

    @property
    def limb(self) -> str:
        """The limb kind the nets were trained for: "leg" for `livelaban train --limb leg` (metadata `limb`), else
        "arm"."""
        return "leg" if self.meta.get("limb") == "leg" else "arm"

    @property
    def mode(self) -> str:
        """The model's kind: "distilled" for one made by `livelaban distill` (metadata `mode`), else "ensemble"."""
        return "distilled" if self.meta.get("mode") == "distilled" else "ensemble"

    @property
    def held_out_accuracy(self) -> float | None:
        """The balanced accuracy on held-out performers' segments (variant nets) that training recorded."""
        acc = self.meta.get("accuracy")
        if isinstance(acc, str):  # written as the repr of a dict
            import ast

            try:
                acc = ast.literal_eval(acc)
            except (ValueError, SyntaxError):
                return None
        value = acc.get("variant_test") if isinstance(acc, dict) else None
        return float(value) if isinstance(value, (int, float)) else None

    def describe(self) -> str:
        """One line for logs: which file, how good, and whether it is a quick (toy) model."""
        acc = self.held_out_accuracy
        line = f"{self.source}, held-out accuracy {acc:.3f}" if acc is not None else f"{self.source}, accuracy unknown"
        line += f", seed {self.meta.get('seed')!r}"
        if self.mode == "distilled":
            line += ", distilled (one net per factor, on the unshifted segment)"
        if self.meta.get("quick"):
            line += " - a QUICK model (livelaban train --quick): for trying training, not for segmenting"
        return line

    def __repr__(self) -> str:
        return (
            f"EffortModel({self.source}, {len(self.feature_names)} features, {self.n_variants} variants, "
            f"{self.meta.get('layout', 'format 1')} layout, {self.rate_hz:g} Hz, seed {self.meta.get('seed')!r})"
        )


def _from_pickle(data: bytes, threads: int, source: str) -> EffortModel:
    return EffortModel(data, threads=threads, source=source)
