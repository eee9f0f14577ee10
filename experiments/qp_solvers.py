"""Issue 4 study: which QP solver could bring the RTI feedback step under the step-time target?

Records every QP of one closed-loop FSG lap (RTI MPC, fest18_real plant), then solves the same
QPs with PIQP's KKT backends (``sparse_ldlt`` as in the loop, the condensed variants and
``sparse_multistage`` on stage-interleaved variables) and with HPIPM through CasADi's conic
interface (a Riccati-based interior point; the QP lifted to its stage-wise form: the previous
input becomes part of the state, so the stage and jerk rows only touch one stage). Prints the
solve-time distribution, iterations and the difference (inf-norm over the QP's variables) to
PIQP converged to 1e-9.

    .venv/bin/python experiments/qp_solvers.py [--laps 1] [--out out/experiments/qp_solvers]

Needs ``../shared`` (the FSG layout). Writes results.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from festgp.control.speed import qss_reference
from festgp.factory import make_controller, make_plant
from festgp.mpc.problem import IA, IDELTA, NW, NZ
from festgp.stats import percentiles
from festgp.study import drive, record_qps
from festgp.track import load_track

FSG = Path(__file__).resolve().parents[2] / "shared/data/tracks/fssim/FSG.yaml"


def _permuted(parts, perm):
    """PIQP's problem parts with the variables reordered (``perm``: new index -> old)."""
    p_mat, c, a_eq, b, g, hl, hu, xl, xu = parts
    full = (p_mat + sp.triu(p_mat, 1).T).tocsr()[perm][:, perm]
    return (sp.triu(full).tocsc(), c[perm], a_eq.tocsr()[:, perm].tocsc(), b,
            g.tocsr()[:, perm].tocsc(), hl, hu, xl[perm], xu[perm])  # fmt: skip


def _stage_order(n):
    """Variable order [z_0, w_0, z_1, w_1, ..., z_N] (new index -> old)."""
    nzv, order = (n + 1) * NZ, []
    for k in range(n + 1):
        order += range(k * NZ, (k + 1) * NZ)
        if k < n:
            order += range(nzv + k * NW, nzv + (k + 1) * NW)
    return np.asarray(order)


def run_piqp(st, qps, solver_cfg, kkt: str, interleave: bool) -> dict:
    """The QPs through PIQP split as the loop's backend splits them (``PIQPBackend.problem``,
    settings from ``solver_cfg``), with the KKT backend ``kkt``."""
    import piqp

    from festgp.mpc.qp_backends import PIQP_PARTS, PIQPBackend, configure_piqp

    backend = PIQPBackend(st, solver_cfg, 0.0)
    perm = _stage_order(st.n) if interleave else None
    solver, ms, iters, xs = None, [], [], []
    for rec in qps:
        parts = backend.problem(*rec["qp"])
        if perm is not None:
            parts = _permuted(parts, perm)
        t0 = time.perf_counter()
        if solver is None:
            solver = piqp.SparseSolver()
            configure_piqp(solver.settings, solver_cfg)
            solver.settings.kkt_solver = getattr(piqp.KKTSolver, kkt)
            solver.setup(*parts)
        else:
            solver.update(**dict(zip(PIQP_PARTS, parts, strict=True)))
        solver.solve()
        ms.append((time.perf_counter() - t0) * 1e3)
        iters.append(solver.result.info.iter)
        x = np.array(solver.result.x)
        if perm is not None:
            x_old = np.empty_like(x)
            x_old[perm] = x
            x = x_old
        xs.append(x)
    return {"solve_ms": percentiles(ms[5:], count=True), "iterations": percentiles(iters), "x": xs}


class Lifted:
    """The QP in HPIPM's stage-wise form: x_0 = dz_0; x_k = (dz_k, dw_{k-1}) for k >= 1;
    u_k = dw_k. Gap rows A x_k + B u_k - x_{k+1} = -c_k; the stage rows of (z_k, w_{k-1}) and the
    jerk row a_k - a_{k-1} belong to stage k; boxes on u, the steering range on x."""

    def __init__(self, st):
        self.st, n = st, st.n
        self.nx, self.nu = [NZ] + [NZ + NW] * n, [NW] * n + [0]
        self.nh = (st.rows["stage"][1] - st.rows["stage"][0]) // n
        self.ng = [1] + [self.nh + 1] * (n - 1) + [self.nh]
        self.off_x, self.off_u, o = [], [], 0
        for k in range(n + 1):
            self.off_x.append(o)
            o += self.nx[k]
            self.off_u.append(o)
            o += self.nu[k]
        self.ny, nzv = o, (n + 1) * NZ
        self.gap, self.lin, r = [], [], 0
        for k in range(n):
            self.gap.append(r)
            r += self.nx[k + 1]
            self.lin.append(r)
            r += self.ng[k]
        self.lin.append(r)
        self.na = r + self.ng[n]
        # original variable -> lifted copy: dz_k in x_k, dw_k in x_{k+1} (cost, stage rows)
        self.state_copy = np.empty(st.n_var, int)
        for k in range(n + 1):
            self.state_copy[k * NZ : (k + 1) * NZ] = self.off_x[k] + np.arange(NZ)
        for k in range(n):
            self.state_copy[nzv + k * NW : nzv + (k + 1) * NW] = (
                self.off_x[k + 1] + NZ + np.arange(NW)
            )
        self.input_copy = self.state_copy.copy()
        for k in range(n):
            self.input_copy[nzv + k * NW : nzv + (k + 1) * NW] = self.off_u[k] + np.arange(NW)

    def convert(self, qp):
        st, n, sc, ic = self.st, self.st.n, self.state_copy, self.input_copy
        px, q, ax, lo, hi = qp
        p_mat = st.p_pattern.copy()
        p_mat.data = np.array(px)
        full = (p_mat + sp.triu(p_mat, 1).T).tocoo()
        h = sp.coo_matrix((full.data, (sc[full.row], sc[full.col])), shape=(self.ny, self.ny))
        g = np.zeros(self.ny)
        g[sc] = q
        a_mat = st.a_pattern.copy()
        a_mat.data = np.array(ax)
        a_mat = a_mat.tocsr()
        rr, cc, vv = [], [], []
        lba, uba = np.zeros(self.na), np.zeros(self.na)
        d0, s0, j0 = st.rows["dynamics"][0], st.rows["stage"][0], st.rows["jerk"][0]
        for k in range(n):
            rows = d0 + k * NZ + np.arange(NZ)
            sub = a_mat[rows].tocoo()
            nxt = (sub.col >= (k + 1) * NZ) & (sub.col < (k + 2) * NZ)
            cols = np.where(sub.col < (n + 1) * NZ, sc[sub.col], ic[sub.col])
            rr += list(self.gap[k] + sub.row[~nxt])
            cc += list(cols[~nxt])
            vv += list(-sub.data[~nxt])
            rr += list(self.gap[k] + np.arange(self.nx[k + 1]))
            cc += list(self.off_x[k + 1] + np.arange(self.nx[k + 1]))
            vv += [-1.0] * self.nx[k + 1]
            rr += list(self.gap[k] + NZ + np.arange(NW))  # the copy: x_{k+1}[w] = u_k
            cc += list(self.off_u[k] + np.arange(NW))
            vv += [1.0] * NW
            lba[self.gap[k] : self.gap[k] + NZ] = -lo[rows]
            uba[self.gap[k] : self.gap[k] + NZ] = -hi[rows]
            rows = s0 + k * self.nh + np.arange(self.nh)
            sub = a_mat[rows].tocoo()
            rr += list(self.lin[k + 1] + sub.row)
            cc += list(sc[sub.col])
            vv += list(sub.data)
            lba[self.lin[k + 1] : self.lin[k + 1] + self.nh] = lo[rows]
            uba[self.lin[k + 1] : self.lin[k + 1] + self.nh] = hi[rows]
            r = self.lin[k] + (0 if k == 0 else self.nh)
            rr.append(r)
            cc.append(self.off_u[k] + IA)
            vv.append(1.0)
            if k > 0:
                rr.append(r)
                cc.append(self.off_x[k] + NZ + IA)
                vv.append(-1.0)
            lba[r], uba[r] = lo[j0 + k], hi[j0 + k]
        a_l = sp.coo_matrix((vv, (rr, cc)), shape=(self.na, self.ny)).tocsc()
        lbx, ubx = np.full(self.ny, -np.inf), np.full(self.ny, np.inf)
        x0r, b0, sr = st.rows["x0"][0], st.rows["box"][0], st.rows["steer"][0]
        lbx[self.off_x[0] : self.off_x[0] + NZ] = lo[x0r : x0r + NZ]
        ubx[self.off_x[0] : self.off_x[0] + NZ] = hi[x0r : x0r + NZ]
        for k in range(n):
            lbx[self.off_u[k] : self.off_u[k] + NW] = lo[b0 + k * NW : b0 + (k + 1) * NW]
            ubx[self.off_u[k] : self.off_u[k] + NW] = hi[b0 + k * NW : b0 + (k + 1) * NW]
            lbx[self.off_x[k + 1] + IDELTA], ubx[self.off_x[k + 1] + IDELTA] = (
                lo[sr + k],
                hi[sr + k],
            )
        return h.tocsc(), g, a_l, lba, uba, lbx, ubx


def run_hpipm(st, qps, tol: float, mode: str = "speed") -> dict:
    import casadi as ca

    lifted = Lifted(st)
    conv = [lifted.convert(r["qp"]) for r in qps]
    h_pat = (sum(abs(c[0]) for c in conv) + sp.eye(lifted.ny)).tocsc()
    a_pat = sum(abs(c[2]) for c in conv).tocsc()
    h_pat.sort_indices()
    a_pat.sort_indices()

    def casadi_sp(m):
        return ca.Sparsity(m.shape[0], m.shape[1], m.indptr.tolist(), m.indices.tolist())

    hs, as_ = casadi_sp(h_pat), casadi_sp(a_pat)
    opts = {"N": st.n, "nx": lifted.nx, "nu": lifted.nu, "ng": lifted.ng, "print_time": False,
            "error_on_fail": False,
            "hpipm": {"mode": mode, "iter_max": 50, "res_g_max": tol, "res_b_max": tol,
                      "res_d_max": tol, "res_m_max": tol}}  # fmt: skip
    solver = ca.conic("hpipm", "hpipm", {"h": hs, "a": as_}, opts)
    ms, iters, xs = [], [], []

    def on_pattern(m, pat):
        """The entries of ``m`` at the non-zeros of ``pat``, in its CSC order."""
        cols = np.repeat(np.arange(pat.shape[1]), np.diff(pat.indptr))
        return np.asarray(m.tocsr()[pat.indices, cols]).ravel()

    for h, g, a_l, lba, uba, lbx, ubx in conv:
        h_data, a_data = on_pattern(h, h_pat), on_pattern(a_l, a_pat)
        t0 = time.perf_counter()
        out = solver(h=ca.DM(hs, h_data), g=g, a=ca.DM(as_, a_data),
                     lba=lba, uba=uba, lbx=lbx, ubx=ubx)  # fmt: skip
        ms.append((time.perf_counter() - t0) * 1e3)
        iters.append(int(solver.stats()["iter_count"]))
        xs.append(np.asarray(out["x"]).ravel()[lifted.state_copy])
    return {"solve_ms": percentiles(ms[5:], count=True), "iterations": percentiles(iters), "x": xs}


def _summary_line(name: str, r: dict) -> str:
    t, it, d = r["solve_ms"], r["iterations"], r["abs_difference_to_reference"]
    return (
        f"{name:>38}: median {t['median']:.2f} ms, p99 {t['p99']:.2f} ms, iterations median "
        f"{it['median']:.0f} p99 {it['p99']:.0f}, |x - x_ref| median {d['median']:.1e} "
        f"p99 {d['p99']:.1e}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--laps", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("out/experiments/qp_solvers"))
    args = ap.parse_args()
    if not FSG.exists():
        raise SystemExit(f"{FSG} not found: this study needs ../shared")
    track = load_track(FSG)
    plant = make_plant(track=track)
    mpc = make_controller("mpc", plant.car.params)
    qps = record_qps(mpc)
    drive(track, mpc, plant, args.laps, qss_reference(track, plant.car.params))
    st = mpc.solver.structure
    print(f"{len(qps)} QPs: {st.n_var} variables, {st.n_con} rows")
    cfg = mpc.config.solver
    tight = dataclasses.replace(
        cfg, piqp_eps_abs=1e-9, piqp_eps_rel=1e-8, piqp_eps_gap=1e-8, piqp_max_iter=200
    )
    runs = {
        "piqp eps 1e-9 (reference)": lambda: run_piqp(st, qps, tight, "sparse_ldlt", False),
        "piqp sparse_ldlt (the loop's)": lambda: run_piqp(st, qps, cfg, "sparse_ldlt", False),
        **{
            f"piqp {kkt}": lambda kkt=kkt: run_piqp(st, qps, cfg, kkt, False)
            for kkt in ("sparse_ldlt_cond", "sparse_ldlt_eq_cond", "sparse_ldlt_ineq_cond")
        },
        "piqp sparse_multistage, stage order": lambda: run_piqp(
            st, qps, cfg, "sparse_multistage", True
        ),
        "hpipm (casadi), tol 1e-4": lambda: run_hpipm(st, qps, 1e-4),
        "hpipm (casadi), tol 1e-6": lambda: run_hpipm(st, qps, 1e-6),
    }
    results, ref = {}, None
    for name, fn in runs.items():
        r = fn()
        xs = r.pop("x")
        ref = xs if ref is None else ref
        diff = [float(np.abs(a - b).max()) for a, b in zip(xs, ref, strict=True)]
        r["abs_difference_to_reference"] = percentiles(diff)
        results[name] = r
        print(_summary_line(name, r), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=1))
    print(f"written {args.out / 'results.json'}")


if __name__ == "__main__":
    main()
