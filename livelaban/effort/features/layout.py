"""The per-frame block of `FeatureStream`, planned by selection (`BlockLayout`): which kinematics columns,
points and statistics each quantity is computed for, and where each sits in the block that one gather at the
end reads the selected features from (`docs/features.md`, "Planned by selection")."""

from __future__ import annotations

import numpy as np

from livelaban.effort.features.catalogue import (
    _TABLE,
    BACK,
    CENTER,
    EVEN,
    FRONT,
    KIND_END,
    KIND_SERIES,
    KIND_START,
    MAX,
    MEAN,
    MIN,
    ZCB,
    _Plan,
    block_scales,
)


class BlockLayout:
    """The stream's layout: `_layout()` reads `plan` and `_lengths` and sets the column counts, the block
    offsets (`_o_*`), the per-frame gather of the kinematics row, `_perm` and `_scale`."""

    plan: _Plan
    _lengths: np.ndarray

    def _layout(self) -> None:
        """Plan by selection: which columns each quantity needs, and where it sits in the per-frame block.

        The block `big` [n_win, limb, width] holds every computed quantity in column slots (rows = frames back
        from the end, or segment lengths from row min_len); `_perm` is where each selected feature sits, and one
        gather then picks every limb's own (`_out_flat`).
        """
        t = _TABLE[self.plan.select]
        kind, col, mask = t[:, 0], t[:, 1], t[:, 2]
        stat = np.where(t[:, 3] == MAX, 1, np.where(t[:, 3] == MIN, 2, 0))

        def need(k: int, m: int, st: int) -> np.ndarray:
            return np.unique(col[(kind == k) & (mask == m) & (stat == st)])

        def first(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # a, then the rest of b
            return np.concatenate((a, np.setdiff1d(b, a))).astype(np.int64)

        slots: dict[tuple[int, int, int], tuple[int, np.ndarray]] = {}
        width = 0

        def alloc(cols: np.ndarray, *keys: tuple[int, int, int]) -> int:
            nonlocal width
            for key in keys:
                slots[key] = (width, cols)
            width += cols.size
            return width - cols.size

        S, ST, EN = KIND_SERIES, KIND_START, KIND_END
        # Kinematics columns. Sums from running prefix sums: C0 over u, C1 over fbc (the front, back and center
        # sums), Cz over uz; the block holds the differences `dl` (even and zc_boundary sums) and f, b, c sums.
        fbc = np.union1d(np.union1d(need(S, FRONT, 0), need(S, BACK, 0)), need(S, CENTER, 0)).astype(np.int64)
        u, uz = first(fbc, need(S, EVEN, 0)), need(S, ZCB, 0)
        self._nu, self._nf, self._nz = u.size, fbc.size, uz.size
        self._o_dl = alloc(u, (S, EVEN, 0))
        alloc(fbc)
        alloc(uz, (S, ZCB, 0))
        self._o_fbc = alloc(fbc, (S, FRONT, 0))
        alloc(fbc, (S, BACK, 0))
        alloc(fbc, (S, CENTER, 0))
        self._want_mid = bool(need(S, CENTER, 0).size)
        # Front and center-second-half extrema: max/min accumulation of k x(e - k) over the window (all rows).
        cm, cn = need(S, CENTER, 1), need(S, CENTER, 2)
        gp, gn = first(cm, need(S, FRONT, 1)), first(cn, need(S, FRONT, 2))
        self._ngp, self._ngn, self._ncm, self._ncn = gp.size, gn.size, cm.size, cn.size
        self._o_g = alloc(gp, (S, FRONT, 1))
        alloc(gn, (S, FRONT, 2))
        # Back and center-first-half extrema: per-start running max/min of i x(s + i), then the center.
        hp, hn = first(cm, need(S, BACK, 1)), first(cn, need(S, BACK, 2))
        self._nhp, self._nhn = hp.size, hn.size
        # Distances from the start: per-start running [sum d, sum i d, sum z d, max d, max i d, max z d].
        ps = np.unique(col[kind == ST])
        self._ns = ps.size
        self._o_h = alloc(hp, (S, BACK, 1))
        alloc(hn, (S, BACK, 2))
        self._o_ts = alloc(ps, (ST, EVEN, 0))
        alloc(ps)
        alloc(ps, (ST, ZCB, 0))
        alloc(ps, (ST, EVEN, 1))
        alloc(ps, (ST, BACK, 1))  # max i d, times 1/L in `_scale`
        alloc(ps, (ST, ZCB, 1))
        self._o_c = alloc(cm, (S, CENTER, 1))
        alloc(cn, (S, CENTER, 2))
        # Even and zc_boundary extrema: per-start running extrema [x over em | z x over zm | x over en | z x over zn].
        em, zm, en, zn = (need(S, m, st) for st in (1, 2) for m in (EVEN, ZCB))
        self._nsp_max, self._nsp = em.size + zm.size, em.size + zm.size + en.size + zn.size
        self._o_sp = alloc(em, (S, EVEN, 1))
        alloc(zm, (S, ZCB, 1))
        alloc(en, (S, EVEN, 2))
        alloc(zn, (S, ZCB, 2))
        zpart = np.zeros(self._nsp, dtype=bool)
        zpart[em.size : em.size + zm.size] = True
        zpart[self._nsp_max + en.size :] = True
        self._sp_z = np.nonzero(zpart)[0]
        self._o_ss = alloc(ps, (ST, FRONT, 0))
        alloc(ps, (ST, BACK, 0))
        alloc(ps, (ST, CENTER, 0))
        # Brute-force maxima of d(s, s + i) over the window, only for the points they are selected for:
        # table points pb = [front only, both, center only], so each is one contiguous run.
        pf, pc = need(ST, FRONT, 1), need(ST, CENTER, 1)
        pb = np.concatenate((np.setdiff1d(pf, pc), np.intersect1d(pf, pc), np.setdiff1d(pc, pf))).astype(np.int64)
        self._pb_f = slice(0, pf.size)
        self._pb_c = slice(pf.size - np.intersect1d(pf, pc).size, pb.size)
        self._o_sf = alloc(pb[self._pb_f], (ST, FRONT, 1))
        self._o_sc = alloc(pb[self._pb_c], (ST, CENTER, 1))
        # Distances from the end: cumulative sums and maxima of [d, k d, z d] over the window (all rows).
        pe = np.unique(col[kind == EN])
        self._ne = pe.size
        self._o_ec = alloc(pe, (EN, EVEN, 0))
        alloc(pe)
        alloc(pe, (EN, ZCB, 0))
        self._o_eg = alloc(pe, (EN, EVEN, 1))
        alloc(pe, (EN, FRONT, 1))  # max k d, times 1/L in `_scale`
        alloc(pe, (EN, ZCB, 1))
        self._o_es = alloc(pe, (EN, FRONT, 0))
        alloc(pe, (EN, BACK, 0))
        alloc(pe, (EN, CENTER, 0))
        pbk, pcc = need(EN, BACK, 1), need(EN, CENTER, 1)
        self._o_eb = alloc(pbk, (EN, BACK, 1))
        self._o_eb2 = alloc(pcc, (EN, CENTER, 1))
        # The points the distances need, and where the start, brute-force and end points sit among them.
        pts = np.union1d(ps, pe).astype(np.int64)
        self._pts = pts
        self._ps_i, self._pe_i = np.searchsorted(pts, ps), np.searchsorted(pts, pe)
        self._pb_i = np.searchsorted(pts, pb)
        self._pc_s = np.searchsorted(ps, pb[self._pb_c])  # the center points among the start points
        self._pbk_i, self._pcc_i = np.searchsorted(pts, pbk), np.searchsorted(pts, pcc)
        self._pcc_e = np.searchsorted(pe, pcc)
        # Per frame, one gather of the kinematics row: the increments of the prefix sums, the ring columns, the
        # per-start and sparse-table columns.
        self._frame_cols = np.concatenate((u, fbc, uz, gp, gn, hp, hn, em, zm, en, zn)).astype(np.int64)
        c = np.cumsum([0, u.size + fbc.size + uz.size, gp.size + gn.size, hp.size + hn.size, self._nsp])
        self._f_inc, self._f_ring, self._f_h, self._f_sp = (slice(c[k], c[k + 1]) for k in range(4))
        # The selected features: positions in the block, and the scale each is multiplied by at the end.
        self._perm = np.empty(self.plan.n_sel, dtype=np.int64)
        for f in range(self.plan.n_sel):
            off, cols = slots[(int(kind[f]), int(mask[f]), int(stat[f]))]
            self._perm[f] = off + int(np.nonzero(cols == col[f])[0][0])
        # Means under zc_boundary divide by a per-frame count: their sums are copied to a slot of their own,
        # divided there, and the scale stays 1.
        zc_mean = np.nonzero((t[:, 3] == MEAN) & (mask == ZCB))[0]
        self._zc_src = self._perm[zc_mean].copy()
        self._o_zm = alloc(zc_mean)
        self._perm[zc_mean] = self._o_zm + np.arange(zc_mean.size)
        self._width = width
        self._scale = block_scales(t, self._lengths)
