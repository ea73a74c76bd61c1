"""The online path: features of every segment ending at the newest complete frame (`FeatureStream`).

O(1) per segment and feature for the segment-independent series; gives what `batch_features` gives on the
same take, frame by frame (`tests/test_features.py`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from livelaban.capture.ring import RingBuffer
from livelaban.effort import kinematics as kin
from livelaban.effort.features.catalogue import (
    _N_POINTS,
    _POS0,
    _ZMASK,
    _Plan,
)
from livelaban.effort.features.layout import BlockLayout
from livelaban.errors import LivelabanError


def _limb_selections(select) -> list[np.ndarray] | None:
    """The limbs' selections when `select` is a list of them; None when it is one limb's (None, an array, a
    list of indices)."""
    if select is None or isinstance(select, np.ndarray) or not len(select):
        return None
    return [np.asarray(s) for s in select] if all(np.ndim(s) == 1 for s in select) else None


class FeatureStream(BlockLayout):
    """Features of every segment [e - L, e], L = min_len..max_len, each time frame e becomes complete.

    Feed normalised points [5, 3] one frame at a time; `lag` frames after frame e arrived, `process` returns
    (e, [max_len - min_len + 1, n_sel] float32), row L - min_len, NaN where e - L < 0 or the segment holds a
    frame whose kinematics row is NaN. History lives in `RingBuffer`s of the last max_len + 1 rows and in
    preallocated per-start tables (running sums and extrema of each segment start), so each frame costs
    O(max_len) per series plus O(1) per segment and feature; only the front and center maxima of the distances
    from the start and the back and center maxima of the distances from the end are brute force over the window.
    Planned by selection: each quantity is computed only for the columns (or points) some selected feature needs.

    Several limbs at once: `select` a list of selections, one per limb (`[selection, ...]`); feed the limbs'
    points [B, 5, 3] and get (e, [rows of limb i, [n_lengths, n_sel_i]]), each limb's the bits a stream of its
    own gives (NaN rows mark only that limb's segments). One pass over every limb plans the union of their
    selections and shares each numpy call among the limbs: for a whole-body performer about two thirds of a
    stream per limb (`bench/bench_features.py --limbs`).

    Examples:
        >>> import numpy as np
        >>> fs = FeatureStream(select=np.array([0, 1]), min_len=10, max_len=20)
        >>> out = [fs.push(np.ones((5, 3), np.float32)) for _ in range(30)]
        >>> out[5] is None, out[6][0], out[29][0], out[29][1].shape, int(np.isnan(out[29][1][:, 0]).sum())
        (True, 0, 23, (11, 2), 4)
    """

    REBASE = 4096  # frames between moves of the running sums' origin

    def __init__(self, *, select: np.ndarray | Sequence[np.ndarray] | None, min_len: int = 10, max_len: int = 110,
                 fps: float = 30.0) -> None:
        if not (isinstance(min_len, (int, np.integer)) and isinstance(max_len, (int, np.integer))) or not (
            1 <= min_len <= max_len
        ):
            raise LivelabanError(f"need integers 1 <= min_len <= max_len, got {min_len!r}, {max_len!r}")
        self.min_len, self.max_len = int(min_len), int(max_len)
        several = _limb_selections(select)
        limbs = None if several is None else len(several)
        if several is None:  # one limb's selection, in the given order
            self.plan = _Plan(None if select is None else np.asarray(select))
            selects = [self.plan.select]
            at = [np.arange(self.plan.n_sel)]
        else:  # planned on the union, each limb's features taken from it
            selects = [_Plan(s).select for s in several]
            self.plan = _Plan(np.unique(np.concatenate(selects)))
            at = [np.searchsorted(self.plan.select, s) for s in selects]
        self.selects = selects  # each limb's features, in the order of its rows
        self.kinematics = kin.Kinematics(fps=fps, limbs=limbs)
        self.limbs = limbs
        self._nb = 1 if limbs is None else limbs
        self.fps = self.kinematics.fps
        self.lag = self.kinematics.lag
        self.n_features = self.plan.n_sel
        n_win = max_len + 1
        self._lengths = lengths = np.arange(min_len, max_len + 1)
        self._half = half = lengths // 2
        lf = lengths.astype(np.float64)[:, None]
        # per length (per frame back), shaped to broadcast on the [length (frame), limb, column] blocks
        self._lf, self._inv, self._two_inv = lf[:, None], 1.0 / lf[:, None], 2.0 / lf[:, None]
        self._kk = np.arange(n_win, dtype=np.float64)[:, None, None]
        j = np.arange(n_win)[None, :]
        # (L - j) / L inside the segment: the back weight at k = j frames before the end, and the front weight
        # at i = j frames after the start; `_w_half` keeps only j >= L - L//2 (the center's half at that end).
        self._w = np.where(j <= lf, (lf - j) / lf, 0.0)
        self._w_half = np.where(j >= lf - half[:, None], self._w, 0.0)
        # The same weights as [j, L] for the brute-force maxima (with L the contiguous axis, a max over j is
        # whole-row operations); for the distance from the start with L descending, the order of the start slots.
        self._w_t, self._w_half_t = (np.ascontiguousarray(w.T) for w in (self._w, self._w_half))
        self._w_t_desc, self._w_half_t_desc = (np.ascontiguousarray(w[::-1].T) for w in (self._w, self._w_half))
        # Index tables by r = e % n_win (the ring slot of the newest frame e), so that no index is computed
        # per frame. Per-start tables are [frame slot, start slot]: frame e updates the contiguous row r.
        r = np.arange(n_win)[:, None]
        self._jrot = ((r - np.arange(n_win)[None, :]) % n_win).astype(np.float64)[:, :, None, None]  # e - start
        self._i_back = (r - lengths) % n_win  # start slots of [e - L, e]
        self._i_mid = ((r - lengths + half) % n_win) * n_win + (r - lengths) % n_win  # at frame e - L + L//2
        self._i_rot = (r - np.arange(n_win)[None, :]) % n_win
        # d(s, s + i) in a [point, i, start slot] table whose start axis holds each start twice (slots
        # s % n_win and s % n_win + n_win), so that the starts e - max_len .. e - min_len are one slice.
        jj = np.arange(n_win)
        slot = (r - jj) % n_win
        self._i_d2 = np.concatenate((jj * 2 * n_win + slot, jj * 2 * n_win + slot + n_win), axis=1)
        self._jj2 = np.concatenate((jj, jj))
        rc = np.arange(n_win + 1)[:, None]  # the prefix sums' ring has n_win + 1 rows
        self._i_cl, self._i_ch = (rc - lengths - 1) % (n_win + 1), (rc - half - 1) % (n_win + 1)
        self._layout()
        # One gather for every limb's features: where each sits in the flattened block [length, limb, slot], limb
        # i's [n_lengths, n_sel_i] as one contiguous run; the scale each is multiplied by at the end.
        n_l, row = self._lengths.size, np.arange(self._lengths.size)[:, None] * self._nb * self._width
        self._out_flat = np.concatenate([(row + i * self._width + self._perm[a]).ravel() for i, a in enumerate(at)])
        self._out_scale = np.concatenate([self._scale[:, a].ravel() for a in at])
        self._out_at = np.cumsum([0] + [n_l * a.size for a in at])
        self._out_shapes = [(n_l, a.size) for a in at]
        self.reset()

    def reset(self) -> None:
        """Forget all history (a fresh stream)."""
        self.kinematics.reset()
        n_win = self.max_len + 1
        n_l = self._lengths.size
        nb = self._nb
        # Every array below has the limb axis just before its column axis: [..., limb, column].
        # The last n_win frames by frame index, each window one contiguous view; frames before the first read as 0.
        self._x = RingBuffer(capacity=n_win, shape=(nb, self._ngp + self._ngn), dtype=np.float64, fill=0.0)
        self._pos = RingBuffer(capacity=n_win, shape=(nb, self._pts.size, 3), dtype=np.float64, fill=0.0)
        self._z = RingBuffer(capacity=n_win, shape=(nb,), dtype=np.float64, fill=0.0)
        # per limb, the newest frame whose row is NaN (frames before the first count as invalid)
        self._last_bad = np.full(nb, -1, dtype=np.int64)
        # Per-start tables [frame slot, start slot, limb, ...] of start s at frame f: [max, min] over i' <= f - s of
        # i' x(s + i') for the back and center columns, then the distance-from-start sums and maxima.
        self._ha = np.zeros((n_win, n_win, nb, self._nhp + self._nhn + 6 * self._ns))
        # Per start slot: [max, min] of x and z x over frames s..e (the even and zc_boundary extrema).
        self._rx = np.zeros((n_win, nb, self._nsp))
        # Running prefix sums [C0 | C1 | Cz], row t % (max_len + 2) for frame t; read by gathers, never as a window,
        # and shifted in place by `_rebase`: a plain array, not a `RingBuffer`.
        self._cring = np.zeros((n_win + 1, nb, self._nu + self._nf + self._nz))
        self._base = 0
        self._d2 = np.zeros((nb, self._pb_i.size, n_win * 2 * n_win))  # d(s, s + i) for the brute-force points
        # The per-frame block and scratch, filled in place (temporaries this size would be mapped and faulted
        # in afresh on every frame).
        nh = self._ha.shape[3]
        shapes = {
            "big": (n_win, nb, self._width), "frame": (nb, self._frame_cols.size),
            "kx": (n_win, nb, self._ngp + self._ngn), "new": (n_win, nb, self._nhp + self._nhn), "mid": (n_l, nb, nh),
            "dh": (n_l, nb, self._nu + self._nf + self._nz),
            "k1": (n_l, nb, self._nf), "k1h": (n_l, nb, self._nf), "tmp": (n_l, nb, self._nf),
            "v3": (n_win, nb, 3 * self._ns), "ys": (nb, self._pb_i.size, n_win, n_l), "dkz": (n_win, nb, 3 * self._ne),
            "ye": (nb, self._pbk_i.size + self._pcc_i.size, n_win, n_l), "sel": (self._out_flat.size,),
            "zs": (n_l, nb), "zc": (n_l, nb, self._zc_src.size), "ts": (n_l, nb, self._ns), "te": (n_l, nb, self._ne),
        }  # fmt: skip
        self._buf = {k: np.zeros(v) for k, v in shapes.items()}

    def process(self, points: np.ndarray, /) -> list[tuple[int, np.ndarray]]:
        """The stage: `[self.push(points)]`, or `[]` while the kinematics window fills."""
        r = self.push(points)
        return [] if r is None else [r]

    def flush(self) -> list[tuple[int, np.ndarray]]:
        """The kinematics' last `lag` frames never come out (they need frames after them)."""
        return []

    def push(self, points: np.ndarray) -> tuple[int, Any] | None:
        """Push one frame [5, 3]; return (e, features [n_lengths, n_sel] float32) or None while filling. With
        a list of selections, points [B, 5, 3] and (e, [features of limb i, [n_lengths, n_sel_i]])."""
        r = self.kinematics.push(points)
        if r is None:
            return None
        e, row = r
        out = self._push(e, row.reshape(self._nb, -1))
        return e, out[0] if self.limbs is None else out

    __call__ = push

    def _push(self, e: int, row: np.ndarray) -> list[np.ndarray]:
        n_win = self.max_len + 1
        r, prv = e % n_win, (e - 1) % n_win
        buf = self._buf
        big = buf["big"]
        blk = big[self.min_len :]  # row L - min_len: segment [e - L, e]
        fr = np.take(row, self._frame_cols, axis=1, out=buf["frame"])
        pos = row[:, _POS0 : _POS0 + 3 * _N_POINTS].reshape(self._nb, _N_POINTS, 3)[:, self._pts]
        z0 = row[:, _ZMASK].copy()
        bad = np.isnan(row).any(axis=1)
        if bad.any():  # frames of NaN rows count as 0 and mark every segment of the limb that holds them
            self._last_bad[bad] = e
            fr[bad] = 0.0
            pos[bad] = 0.0
            z0[bad] = 0.0
        self._x.push(e, fr[:, self._f_ring])
        self._pos.push(e, pos)
        self._z.push(e, z0)
        lo = e - self.max_len  # windows of frames e - max_len .. e, reversed: newest first, [k] at frame e - k
        z = self._z.window(lo, e + 1)[::-1]
        ha = self._ha
        if self._nu + self._nz:
            self._prefix_sums(e, fr, z0, blk)
        if self._ngp + self._ngn:
            kx = np.multiply(self._kk, self._x.window(lo, e + 1)[::-1], out=buf["kx"])
            o, ngp, ngn = self._o_g, self._ngp, self._ngn
            np.maximum.accumulate(kx[..., :ngp], axis=0, out=big[..., o : o + ngp])
            np.minimum.accumulate(kx[..., ngp:], axis=0, out=big[..., o + ngp : o + ngp + ngn])
        nhp, nhs = self._nhp, self._nhp + self._nhn
        if nhs:  # per-start [max, min] of i x(s + i), i = e - s: row r from row r - 1
            new = np.multiply(self._jrot[r], fr[:, self._f_h], out=buf["new"])
            np.maximum(ha[prv, ..., :nhp], new[..., :nhp], out=ha[r, ..., :nhp])
            np.minimum(ha[prv, ..., nhp:nhs], new[..., nhp:], out=ha[r, ..., nhp:nhs])
        d = None
        if self._pts.size:
            pr = self._pos.window(lo, e + 1)[::-1]
            d = kin._norm(pr - pr[0])  # d[k] = |p(e - k) - p(e)|, [n_win, limb, n_points]
        ns = self._ns
        if ns:  # per-start sums and maxima of d(s, e) = d[e - s]: [sum d, sum i d, sum z d, max d, max i d, max z d]
            v3 = buf["v3"]
            assert d is not None  # starts' distances need the points (planned together)
            v = v3[..., :ns]
            v[...] = d[self._i_rot[r]][..., self._ps_i]
            np.multiply(self._jrot[r], v, out=v3[..., ns : 2 * ns])
            np.multiply(z0[:, None], v, out=v3[..., 2 * ns :])
            np.add(ha[prv, ..., nhs : nhs + 3 * ns], v3, out=ha[r, ..., nhs : nhs + 3 * ns])
            np.maximum(ha[prv, ..., nhs + 3 * ns :], v3, out=ha[r, ..., nhs + 3 * ns :])
        nh = ha.shape[3]
        if nh:
            ha[r, r] = 0.0  # the start e itself
            blk[..., self._o_h : self._o_h + nh] = ha[r][self._i_back[r]]
            mid = None
            if self._ncm + self._ncn or ns:
                mid = np.take(ha.reshape(n_win * n_win, self._nb, nh), self._i_mid[r], axis=0, out=buf["mid"])
            if self._ncm + self._ncn:
                o, ngp, ncm, ncn = self._o_c, self._ngp, self._ncm, self._ncn
                g = big[self._half, :, self._o_g : self._o_g + ngp + self._ngn]
                assert mid is not None
                np.maximum(g[..., :ncm], mid[..., :ncm], out=blk[..., o : o + ncm])
                np.minimum(g[..., ngp : ngp + ncn], mid[..., nhp : nhp + ncn], out=blk[..., o + ncm : o + ncm + ncn])
            if ns:
                assert mid is not None
                self._start_block(e, d, blk, mid[..., nhs:])
        if self._nsp:
            self._running_extrema(r, fr[:, self._f_sp], z0, blk)
        if self._ne:
            self._end_block(d, z, big, blk)
        if self._zc_src.size:
            zs = np.cumsum(z, axis=0)[self._lengths]  # frames of the segment in the zc_boundary mask, [L, limb]
            inv = np.divide(1.0, zs, out=buf["zs"], where=zs > 0)
            inv[zs == 0] = 0.0  # the mean of an empty mask is 0
            zsum = np.take(blk, self._zc_src, axis=2, out=buf["zc"])
            np.multiply(zsum, inv[..., None], out=blk[..., self._o_zm :])
        sel = np.take(blk.reshape(-1), self._out_flat, out=buf["sel"], mode="wrap")
        flat = np.empty(sel.size, dtype=np.float32)
        np.multiply(sel, self._out_scale, out=flat)
        first_bad = e - self._last_bad - self.min_len  # rows L >= e - last_bad hold a NaN row
        out = []
        for i, shape in enumerate(self._out_shapes):
            rows = flat[self._out_at[i] : self._out_at[i + 1]].reshape(shape)
            if first_bad[i] < shape[0]:
                rows[max(int(first_bad[i]), 0) :] = np.nan
            out.append(rows)
        return out

    def _prefix_sums(self, e, fr, z0, blk) -> None:
        """Sums of the kinematics columns: running prefix sums C(t) = [sum x, sum (tau - base) x, sum z x]."""
        nu, nf, nz = self._nu, self._nf, self._nz
        n_c = self.max_len + 2
        if e - self._base >= self.REBASE:
            self._rebase(e)
        inc = fr[:, self._f_inc]
        inc[:, nu : nu + nf] *= e - self._base
        inc[:, nu + nf :] *= z0[:, None]
        cr = self._cring
        rc = e % n_c
        cur = np.add(cr[(e - 1) % n_c], inc, out=cr[rc])
        dl = blk[..., self._o_dl : self._o_dl + nu + nf + nz]
        np.subtract(cur, cr[self._i_cl[rc]], out=dl)
        if not nf:
            return
        buf = self._buf
        t = float(e - self._base)
        c0l, c1l = dl[..., :nf], dl[..., nu : nu + nf]
        o = self._o_fbc
        front, back, center = blk[..., o : o + nf], blk[..., o + nf : o + 2 * nf], blk[..., o + 2 * nf : o + 3 * nf]
        k1l = np.multiply(t, c0l, out=buf["k1"])
        np.subtract(k1l, c1l, out=k1l)  # sum over k <= L of k x(e - k)
        np.multiply(k1l, self._inv, out=front)
        np.subtract(c0l, front, out=back)
        if not self._want_mid:
            return
        dh = np.subtract(cur, cr[self._i_ch[rc]], out=buf["dh"])
        c0h = dh[..., :nf]
        k1h = np.multiply(t, c0h, out=buf["k1h"])
        np.subtract(k1h, dh[..., nu : nu + nf], out=k1h)
        self._center(c0l, k1l, c0h, k1h, center)

    def _center(self, c0l, k1l, c0h, k1h, out) -> None:
        """two_inv (k1h + L (c0l - c0h) - (k1l - k1h)), in this order of operations (k1h is overwritten)."""
        tmp = self._buf["tmp"][..., : out.shape[-1]]
        np.subtract(c0l, c0h, out=tmp)
        np.multiply(self._lf, tmp, out=tmp)
        np.add(k1h, tmp, out=tmp)
        np.subtract(k1l, k1h, out=k1h)
        np.subtract(tmp, k1h, out=tmp)
        np.multiply(self._two_inv, tmp, out=out)

    def _rebase(self, e: int) -> None:
        """Move the origin of the running sums to frame e - 1 so that they stay small on endless streams."""
        nu, nf = self._nu, self._nf
        n_c = self.max_len + 2
        cr = self._cring
        new_base = e - 1
        cr[..., nu : nu + nf] -= (new_base - self._base) * cr[..., :nf]
        cr -= cr[(e - 1) % n_c].copy()
        self._base = new_base

    def _running_extrema(self, r, vals, z0, blk) -> None:
        """Even and zc_boundary extrema: per start, the running max and min of x and z x over frames s..e."""
        nmax, nsp = self._nsp_max, self._nsp
        vals[:, self._sp_z] *= z0[:, None]
        rx = self._rx
        np.maximum(rx[..., :nmax], vals[:, :nmax], out=rx[..., :nmax])
        np.minimum(rx[..., nmax:], vals[:, nmax:], out=rx[..., nmax:])
        rx[r] = vals  # the start e itself
        blk[..., self._o_sp : self._o_sp + nsp] = rx[self._i_back[r]]

    def _start_block(self, e, d, blk, mid) -> None:
        """Distances from the start: sums from the per-start table, front and center maxima brute force."""
        n_win = self.max_len + 1
        r = e % n_win
        ns = self._ns
        o = self._o_ts
        a0l, a1l = blk[..., o : o + ns], blk[..., o + ns : o + 2 * ns]
        a0h, a1h, mbh = mid[..., :ns], mid[..., ns : 2 * ns], mid[..., 4 * ns : 5 * ns]
        o = self._o_ss
        front, back, center = blk[..., o : o + ns], blk[..., o + ns : o + 2 * ns], blk[..., o + 2 * ns : o + 3 * ns]
        np.multiply(a1l, self._inv, out=back)
        np.subtract(a0l, back, out=front)
        tmp = self._buf["ts"]
        np.subtract(a0l, a0h, out=tmp)
        np.multiply(self._lf, tmp, out=tmp)
        np.add(a1h, tmp, out=tmp)
        np.subtract(tmp, a1l - a1h, out=tmp)
        np.multiply(self._two_inv, tmp, out=center)
        nb = self._pb_i.size
        if not nb:
            return
        # d(e - i, e), i = 0..max_len (d[0] = 0), as [limb, point, i]
        self._d2[..., self._i_d2[r]] = d[self._jj2][..., self._pb_i].transpose(1, 2, 0)
        a = (e - self.max_len) % n_win
        dg = self._d2.reshape(self._nb, nb, n_win, 2 * n_win)[..., a : a + self._lengths.size]  # [limb, point, i, L desc]
        y = self._buf["ys"]
        f, c = self._pb_f, self._pb_c
        if f.stop > f.start:
            yf = np.multiply(self._w_t_desc, dg[:, f], out=y[:, f])
            blk[::-1, :, self._o_sf : self._o_sf + f.stop] = yf.max(axis=2).transpose(2, 0, 1)  # (a strided `out=` is slower)
        if c.stop > c.start:
            second = 2.0 * np.multiply(self._w_half_t_desc, dg[:, c], out=y[:, c]).max(axis=2)  # [limb, point, L desc]
            o, n = self._o_sc, c.stop - c.start
            np.maximum(self._two_inv * mbh[..., self._pc_s], second.transpose(2, 0, 1)[::-1], out=blk[..., o : o + n])

    def _end_block(self, d, z, big, blk) -> None:
        """Distances from the end: cumulative sums and maxima over the window, back and center maxima brute force."""
        ne = self._ne
        dkz = self._buf["dkz"]
        de = dkz[..., :ne]
        de[...] = d[..., self._pe_i]  # d[k] = |p(e - k) - p(e)|
        np.multiply(self._kk, de, out=dkz[..., ne : 2 * ne])
        np.multiply(z[..., None], de, out=dkz[..., 2 * ne :])
        oc, og = self._o_ec, self._o_eg
        c = np.cumsum(dkz, axis=0, out=big[..., oc : oc + 3 * ne])
        gmax = np.maximum.accumulate(dkz, axis=0, out=big[..., og : og + 3 * ne])
        cl = c[self.min_len :]
        ch = c[self._half]
        o = self._o_es
        front, back, center = blk[..., o : o + ne], blk[..., o + ne : o + 2 * ne], blk[..., o + 2 * ne : o + 3 * ne]
        np.multiply(cl[..., ne : 2 * ne], self._inv, out=front)
        np.subtract(cl[..., :ne], front, out=back)
        tmp = self._buf["te"]
        np.subtract(cl[..., :ne], ch[..., :ne], out=tmp)
        np.multiply(self._lf, tmp, out=tmp)
        np.add(ch[..., ne : 2 * ne], tmp, out=tmp)
        np.subtract(tmp, cl[..., ne : 2 * ne] - ch[..., ne : 2 * ne], out=tmp)
        np.multiply(self._two_inv, tmp, out=center)
        nb, nc = self._pbk_i.size, self._pcc_i.size
        if not nb + nc:
            return
        y = self._buf["ye"]
        if nb:  # [limb, point, k, L]
            y = np.multiply(self._w_t, d[..., self._pbk_i].transpose(1, 2, 0)[..., None], out=y[:, :nb])
            blk[..., self._o_eb : self._o_eb + nb] = y.max(axis=2).transpose(2, 0, 1)
        if nc:
            y = np.multiply(self._w_half_t, d[..., self._pcc_i].transpose(1, 2, 0)[..., None], out=self._buf["ye"][:, nb:])
            first = 2.0 * y.max(axis=2).transpose(2, 0, 1)
            gmh = gmax[self._half, :, ne : 2 * ne]
            np.maximum(self._two_inv * gmh[..., self._pcc_e], first, out=blk[..., self._o_eb2 : self._o_eb2 + nc])
