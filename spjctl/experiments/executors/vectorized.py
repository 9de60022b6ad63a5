"""Vectorized executor: all episodes of a chunk stepped together in NumPy.

For simulator drivers with a DH model and the analytic camera, one iteration
of :func:`spjctl.loop.run_loop` is, for every active episode at once: float64
forward kinematics and eJe (22) (:mod:`.batched`), the exact projection of the
target's points (the analytic camera's features and true depths), the law
((12), (15), (5), (16), or roll-first mode (25)-(26) in the fast path's closed
form, with the tie break), the adaptive gain (24), saturation, the safety
supervisor's joint-limit check, the loop's stop checks, and the metrics of
:class:`spjctl.metrics.MetricsAccumulator` kept as arrays. Python runs once per
step, not once per episode-step; finished episodes leave the active set.

What differs from the single-episode loop, and why it does not change answers:

- the pose estimate for switching and MESM is the exact pose, which is what
  ``cv2.solvePnP`` returns from exact (noise-free) points up to round-off;
- kinematics are the DH model in float64 (the simulator's camera pose comes
  from the same model), with the operations in a different order: round-off
  differences of ~1e-16, which a stable trajectory does not grow;
- where an exact equilibrium lets round-off decide (ESM started at exactly
  180 deg: a ~1e-15 command that grows ~100x per step) the outcome can differ;
  :func:`equilibrium_note` names such episodes.

Anything else (camera noise, rendered/real cameras, acceleration limits, dry
runs, real time, a part Jacobian on several joints, injected errors, a law
without a form here -- the Table 10 laws -- and MESM with the solvePnP pose) is
said by :func:`vector_reason` and runs through the single-episode loop, as do
recorded episodes (``--record``: the loop writes the MCAP; writing logs from
the arrays after a chunk is not done yet).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from spjctl.config import RunConfig
from spjctl.experiments.executors import batched as bt
from spjctl.experiments.executors.vecmetrics import REASON_CODES
from spjctl.experiments.executors.vecmetrics import Acc as _Acc
from spjctl.experiments.executors.vecmetrics import result as _result
from spjctl.kinematics import DHChain
from spjctl.step import SIGMA_FULL, SIGMA_RFM

Array = np.ndarray

#: Laws with a vectorized form (codes used in the arrays).
LAW_CODES = {"esm": 0, "spjesm": 1, "spjasm": 2, "jpc_current": 3, "jpc_desired": 4, "mjp": 5, "mesm": 6}
GAIN_INPUTS = {"feature_error": 0, "joint_command": 1, "visp": 2}
_R = {name: i for i, name in enumerate(REASON_CODES)}


def vector_reason(cfg: RunConfig) -> str | None:
    """Why ``cfg`` cannot run vectorized (None when it can)."""
    c = cfg.controller
    if c.law not in LAW_CODES:
        return f"law {c.law} has no vectorized form"
    if cfg.camera.kind != "analytic":
        return f"camera {cfg.camera.kind} (only the analytic camera is vectorized)"
    if cfg.camera.noise_px > 0.0:
        return "camera noise (seeded per episode in the loop)"
    if cfg.inject.active() or cfg.camera.depth not in (None, "true"):
        return "injected errors (inject.*, camera.depth)"
    if c.tie_break.rule != "ties":
        return "tie_break.rule band (the older rule, kept for replay)"
    if cfg.camera.fov == "enforce":
        return "camera.fov enforce"
    if cfg.safety.accel_limit is not None:
        return "safety.accel_limit"
    if cfg.dry_run or cfg.loop.realtime:
        return "dry run / real time"
    if c.law == "mesm" and cfg.camera.pose_source == "pnp":
        # MESM's command reads the pose every step; solvePnP's round-off (~1e-10) changes it
        # measurably near 180 deg, so it runs where that estimate is made (camera.pose_source
        # truth vectorizes).
        return "MESM with the solvePnP pose estimate"
    if c.part_jacobian is not None:
        cols = {p.joint for p in c.part_jacobian}
        if len(cols) != 1:
            return "a part Jacobian on several joints"
    return None


@dataclass(frozen=True)
class Model:
    """What the executor needs from a driver: its DH model and static facts."""

    chain: DHChain
    eMc: Array
    q0: Array
    q_min: Array
    q_max: Array
    qdot_max: Array
    roll_joint: int
    simulated: bool


def driver_model(driver: Any) -> Model | str:
    """The driver's kinematic model, or why it has none the executor can step.

    A driver qualifies when it integrates q <- q + q_dot dt itself (a kinematic
    simulator: ``driver.model.chain`` is a :class:`DHChain`) and sees through
    the analytic camera; the core reads these attributes, it never imports a driver.
    """
    hook = getattr(driver, "kinematic_model", None)
    model = hook() if callable(hook) else getattr(driver, "model", None)
    chain = getattr(model, "chain", None)
    if not isinstance(chain, DHChain):
        return f"driver {driver.info.name} has no DH model the executor can step"
    if type(getattr(driver, "camera", None)).__name__ != "AnalyticCamera" or not driver.info.simulated:
        return f"driver {driver.info.name} is not a kinematic simulator with the analytic camera"
    info = driver.info
    if getattr(info, "s_star", None) is not None or getattr(info, "injected", None) is not None:
        return f"driver {info.name} reports injected errors"
    return Model(chain, np.asarray(info.eMc, float), np.asarray(driver.q, float).copy(), np.asarray(info.q_min, float),
                 np.asarray(info.q_max, float), np.asarray(info.qdot_max, float), info.roll_joint, info.simulated)


def _params(cfgs: list[RunConfig], model: Model) -> dict[str, Array]:
    """Per-episode constants as arrays (one Python pass per episode, before stepping)."""
    from spjctl.controller import Controller
    from spjctl.target import Target

    n = model.chain.n
    eRc, etc = model.eMc[:3, :3], model.eMc[:3, 3]
    cols: dict[str, list[Any]] = {}

    def put(**kw: Any) -> None:
        for k, v in kw.items():
            cols.setdefault(k, []).append(v)

    q0 = np.stack([np.asarray(c.robot.q0, float) if c.robot.q0 is not None else model.q0 for c in cfgs])
    fRe, fte, _ = bt.fk_and_jacobian(model.chain, q0)
    fRc, ftc = bt.compose(fRe, fte, np.broadcast_to(eRc, fRe.shape), etc)
    for i, cfg in enumerate(cfgs):
        tg = Target(cfg)
        ctrl = Controller(cfg.controller, tg.s_star, tg.Z_star, tg.cdMo, model.eMc, n, model.roll_joint,
                          model.chain, (model.q_min, model.q_max))
        cc, g, lp = cfg.controller, cfg.controller.gain, cfg.loop
        j = int(np.flatnonzero(np.any(ctrl.J_p != 0.0, axis=0))[0])
        w = ctrl.cVe @ ctrl.J_p[:, j]
        fMo = np.eye(4)
        fMo[:3, :3], fMo[:3, 3] = fRc[i], ftc[i]
        fMo = fMo @ tg.cMo0  # the simulator's fMo = fMc(q0) cMo0, on the float64 model
        vmax = model.qdot_max
        if cfg.robot.speed_limit is not None:
            vmax = np.broadcast_to(np.asarray(cfg.robot.speed_limit, float), (n,)).copy()
        margin = math.radians(cfg.safety.position_margin_deg or 0.0) if model.simulated else math.radians(
            5.0 if cfg.safety.position_margin_deg is None else cfg.safety.position_margin_deg)
        put(points=tg.points_o, fRo=fMo[:3, :3], fto=fMo[:3, 3], s_star=ctrl.s_star.reshape(-1), L_star=ctrl.L_star,
            cdR=tg.cdMo[:3, :3], cdt=tg.cdMo[:3, 3], cdMo_inv=np.linalg.inv(tg.cdMo), cVe=ctrl.cVe,
            LsVe=ctrl.L_star @ ctrl.cVe, law=LAW_CODES[cc.law], const=g.kind == "constant", lam=g.lam, lam0=g.lam0,
            lam_inf=g.lam_inf, slope0=g.slope0, gin=GAIN_INPUTS[g.input], switching=ctrl.switching,
            eps=ctrl.epsilon, hyst=ctrl.hysteresis, hyst_mode=cc.switching == "hysteresis", rfm_joint=j, w=w,
            lsw=ctrl.L_star @ w, kappa=cc.tie_break.kappa if ctrl.tie_joint >= 0 else 0.0,
            tie_joint=ctrl.tie_joint, band=math.radians(cc.tie_break.band_deg), tie_tol=cc.tie_break.tol,
            tie_obj=ctrl.tie,
            thr=lp.threshold, coarse=lp.coarse_threshold, divf=lp.divergence_factor, max_it=lp.max_iterations,
            dt=lp.dt, sat=cfg.robot.saturate, vmax=vmax, guard_v=cfg.robot.saturate or not model.simulated,
            q_min=model.q_min, q_max=model.q_max, lo=model.q_min + margin, hi=model.q_max - margin, margin=margin)
    tie_objs = cols.pop("tie_obj")
    P = {k: np.asarray(v) for k, v in cols.items()}
    P["tie_obj"] = np.empty(len(tie_objs), dtype=object)  # each episode's spjctl.tiebreak.TieBreak
    P["tie_obj"][:] = tie_objs
    P["q0"] = q0
    return P


def _gain(G: dict[str, Array], sel: Array, err_inf: Array, u_inf: Array, factor: float) -> Array:
    x = np.where(G["gin"][sel] == 0, err_inf, np.where(G["gin"][sel] == 1, u_inf, factor * u_inf))
    lam = bt.adaptive_gain(x, G["lam0"][sel], G["lam_inf"][sel], G["slope0"][sel])
    return np.where(G["const"][sel], G["lam"][sel], lam)


def _tie_dirs(G: dict[str, Array], sel: Array, cand: Array, ae: Array, na: Array, err: Array, delta: Array,
              cR: Array, ct: Array, eJe: Array, q: Array) -> Array:
    """Joint direction of the tie break's floor for the candidates (NaN: none), from each episode's own
    :class:`spjctl.tiebreak.TieBreak` (the loop's rule and state; candidates are the few steps at a tie)."""
    d = np.full(len(sel), np.nan)
    for b in np.flatnonzero(cand):
        i = sel[b]
        tb = G["tie_obj"][i]
        cMo = np.eye(4)
        cMo[:3, :3], cMo[:3, 3] = cR[i], ct[i]
        tb.q = q[i]
        r = tb(float(ae[b]), float(na[b]), float(err[b]), float(delta[b]), cMo, eJe[i])
        if r is not None:
            d[b] = r
    return d


def _law(G: dict[str, Array], sigma: Array, s: Array, Z: Array, e: Array, err: Array, err_inf: Array,
         delta: Array, cR: Array, ct: Array, eJe: Array, cmax: Array, q: Array) -> tuple[Array, ...]:
    """(qdot, cond, lam, tie, rank) of every active episode's law."""
    A, n = eJe.shape[0], eJe.shape[2]
    qdot = np.zeros((A, n))
    cond, lam, rank = np.ones(A), np.zeros(A), np.ones(A, int)
    tie = np.zeros(A, bool)
    law = G["law"]
    L = bt.interaction(s, Z)
    rfm = np.flatnonzero(sigma == SIGMA_RFM)
    if rfm.size:  # roll-first mode (25)-(26) in closed form, as spjctl.fastpath
        a = np.einsum("bij,bj->bi", L[rfm], G["w"][rfm]) + G["lsw"][rfm]
        ae = np.einsum("bi,bi->b", a, e[rfm])
        aa = np.einsum("bi,bi->b", a, a)
        with np.errstate(divide="ignore", invalid="ignore"):
            uj = np.where(aa > 0.0, ae / aa, 0.0)
            na = np.sqrt(aa)
            kap = G["kappa"][rfm]
            brk = (kap > 0.0) & (G["tie_joint"][rfm] == G["rfm_joint"][rfm]) & (err[rfm] > 0.0) & (aa > 0.0)
            # Where the tie break can fire (spjctl.tiebreak): a round-off tie, a 180 deg goal tie, or a push on.
            cand = brk & ((np.abs(ae) <= G["tie_tol"][rfm] * na * err[rfm])
                          | (math.pi - np.abs(delta[rfm]) <= G["band"][rfm])
                          | (np.abs(ae) < kap * na * err[rfm])  # a possible stall (its state is in the object)
                          | np.fromiter((G["tie_obj"][i].latched is not None or G["tie_obj"][i].prev_ratio < math.inf
                                         for i in rfm), bool, rfm.size))
            brk = np.zeros(rfm.size, bool)
            if cand.any():
                d = _tie_dirs(G, rfm, cand, ae, na, err[rfm], delta[rfm], cR, ct, eJe, q)
                brk = np.isfinite(d)
                uj = np.where(brk, -np.where(brk, d, 0.0) * kap * err[rfm] / na, uj)
        lr = _gain(G, rfm, err_inf[rfm], np.abs(uj), 2.0)
        qdot[rfm, G["rfm_joint"][rfm]] = -(2.0 * lr) * uj
        lam[rfm], tie[rfm] = lr, brk
        cond[rfm] = np.where(aa > 0.0, 1.0, math.inf)
        rank[rfm] = np.where(aa > 0.0, 1, 0)
        cond[rfm] = np.where(np.isfinite(aa), cond[rfm], math.nan)  # non-finite J_sp: named by the caller
    rest = sigma != SIGMA_RFM
    groups: list[tuple[Array, Callable[[Array], Array], float]] = [
        (np.flatnonzero(rest & ((sigma == SIGMA_FULL) | (law == 0))),
         lambda i: np.matmul(np.matmul(L[i] + G["L_star"][i], G["cVe"][i]), eJe[i]), 2.0),
        (np.flatnonzero(rest & (sigma == 0) & (law == 3)),
         lambda i: np.matmul(np.matmul(L[i], G["cVe"][i]), eJe[i]), 1.0),
        (np.flatnonzero(rest & (sigma == 0) & (law == 4)), lambda i: np.matmul(G["LsVe"][i], eJe[i]), 1.0),
    ]
    mesm = np.flatnonzero(rest & (sigma == 0) & (law == 6))
    if mesm.size:  # T of (16) from the pose: twist of cMo cdMo^-1
        R, t = bt.compose(cR[mesm], ct[mesm], G["cdMo_inv"][mesm][:, :3, :3], G["cdMo_inv"][mesm][:, :3, 3])
        Tinv = np.linalg.inv(bt.twist(R, t))

        def j_mesm(i: Array, Tinv: Array = Tinv) -> Array:
            return np.matmul(np.matmul(L[i] + np.matmul(G["L_star"][i], Tinv), G["cVe"][i]), eJe[i])

        groups.append((mesm, j_mesm, 2.0))
    for ix, jac, factor in groups:
        if ix.size:
            u, r, c = bt.lstsq_solve(jac(ix), e[ix], cmax[ix])
            lg = _gain(G, ix, err_inf[ix], np.abs(u).max(axis=1), factor)
            qdot[ix] = -(factor * lg)[:, None] * u
            cond[ix], lam[ix], rank[ix] = c, lg, r
    mjp = np.flatnonzero(rest & (sigma == 0) & (law == 5))
    if mjp.size:  # (5): mean of the two pseudo-inverses; the worse cond reported
        Pc, rc, cc = bt.pinv_matrix(np.matmul(np.matmul(L[mjp], G["cVe"][mjp]), eJe[mjp]))
        Pd, rd, cd = bt.pinv_matrix(np.matmul(G["LsVe"][mjp], eJe[mjp]))
        u = np.einsum("bij,bj->bi", Pc + Pd, e[mjp])
        lg = _gain(G, mjp, err_inf[mjp], np.abs(u).max(axis=1), 0.5)
        qdot[mjp] = -(0.5 * lg)[:, None] * u
        cond[mjp], lam[mjp], rank[mjp] = np.where(cc >= cd, cc, cd), lg, np.where(cc >= cd, rc, rd)
    return qdot, cond, lam, tie, rank


def _update_sigma(G: dict[str, Array], sigma: Array, delta: Array) -> Array:
    """(25)-(26) for the switching episodes, as :meth:`Controller._update_sigma`."""
    ad = np.abs(delta)
    eps = G["eps"]
    new = np.where(sigma == 0, np.where(ad > eps, SIGMA_RFM, SIGMA_FULL),
                   np.where(sigma == SIGMA_RFM, np.where(ad <= eps, SIGMA_FULL, SIGMA_RFM),
                            np.where(G["hyst_mode"] & (ad > eps + G["hyst"]), SIGMA_RFM, SIGMA_FULL)))
    new = np.where(np.isfinite(delta), new, np.where(sigma == 0, SIGMA_RFM, sigma))
    return np.where(G["switching"], new, sigma)


def run_group(cfgs: list[RunConfig], model: Model, thresholds: list[float]) -> list[dict[str, Any]]:
    """Run the episodes ``cfgs`` (same driver model) in lockstep; one result dict each."""
    B, _n = len(cfgs), model.chain.n
    P = _params(cfgs, model)
    thr = np.asarray(thresholds, float)
    acc = _Acc(B, thr.size)
    q = P["q0"].copy()
    t = np.zeros(B)
    sigma = np.zeros(B, int)
    err0 = np.full(B, math.nan)
    reason = np.zeros(B, int)
    detail = [""] * B
    lastR, lastt = np.zeros((B, 3, 3)), np.zeros((B, 3))
    eRc, etc = model.eMc[:3, :3], model.eMc[:3, 3]
    act = np.arange(B)
    G = P
    k = 0
    while act.size:
        G = {name: v[act] for name, v in P.items()}
        while True:
            ended = _iterate(model.chain, k, act, G, P, q, t, sigma, err0, reason, detail, acc, lastR, lastt,
                             eRc, etc, thr)
            k += 1
            over = act[(reason[act] == 0) & (k >= G["max_it"])]
            for i in over:
                reason[i], detail[i] = _R["budget"], f"{int(P['max_it'][i])} iterations"
            if ended or over.size:
                act = act[reason[act] == 0]
                break
    return [_result(i, reason, detail, acc, lastR, lastt, P, thresholds) for i in range(B)]


def _iterate(chain: DHChain, k: int, act: Array, G: dict[str, Array], P: dict[str, Array], q: Array, t: Array,
             sigma: Array, err0: Array, reason: Array, detail: list[str], acc: _Acc, lastR: Array, lastt: Array,
             eRc: Array, etc: Array, thr: Array) -> bool:
    """One iteration of run_loop for the active episodes; True when some ended."""
    qa = q[act]
    fRe, fte, eJe = bt.fk_and_jacobian(chain, qa)
    fRc, ftc = bt.compose(fRe, fte, np.broadcast_to(eRc, fRe.shape), etc)
    cR, ct = bt.relative(fRc, ftc, G["fRo"], G["fto"])  # cMo_true
    d = ct[:, 2]
    acc.d0[act] = np.where(np.isnan(acc.d0[act]), d, acc.d0[act])
    acc.dmin[act] = np.minimum(acc.dmin[act], d)
    acc.dmax[act] = np.maximum(acc.dmax[act], d)
    lastR[act], lastt[act] = cR, ct
    P3 = np.einsum("bkj,bij->bki", G["points"], cR) + ct[:, None, :]
    Z = P3[:, :, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (P3[:, :, :2] / Z[:, :, None]).reshape(len(act), -1)
    stop = np.zeros(len(act), int)
    behind = np.any(Z <= 0.0, axis=1)
    finite = np.isfinite(qa.sum(1) + s.sum(1) + Z.sum(1) + cR.sum((1, 2)) + ct.sum(1))
    stop[behind] = _R["point_behind_camera"]
    stop[~behind & ~finite] = _R["nan"]
    ok = stop == 0
    e = s - G["s_star"]
    err = np.sqrt(np.einsum("bi,bi->b", e, e))
    err_inf = np.abs(e).max(axis=1)
    delta = bt.roll_error(G["cdR"], cR)
    sig = _update_sigma(G, sigma[act], delta)
    sig = np.where(ok, sig, sigma[act])
    with np.errstate(all="ignore"):
        qdot, cond, _lam, tie, _rank = _law(G, sig, np.where(ok[:, None], s, 0.0), np.where(ok[:, None], Z, 1.0), e,
                                           err, err_inf, delta, cR, ct, eJe,
                                           np.minimum(acc.max_cond[act], acc.cond_full[act]), qa)
    sigma[act] = sig
    lin = ok & np.isnan(cond)  # the reference raises LinAlgError on a non-finite task Jacobian
    stop[lin] = _R["error"]
    ok &= ~lin
    e0 = np.where(np.isnan(err0[act]) & ok, err, err0[act])
    err0[act] = e0
    zero = np.zeros_like(qdot)
    ctl = np.flatnonzero(ok)
    acc.control(act[ctl], sig[ctl], err[ctl], cond[ctl], qdot[ctl], thr)
    conv = ok & (err < G["thr"])
    cv = np.flatnonzero(conv)
    if cv.size:
        acc.step(act[cv], sig[cv], err[cv], cond[cv], zero[cv], zero[cv], tie[cv], G["coarse"][cv])
        stop[conv] = _R["converged"]
    go = ok & ~conv
    nanc = go & ~np.isfinite(qdot.sum(1))
    stop[nanc] = _R["nan"]
    go &= ~nanc
    with np.errstate(invalid="ignore"):
        ratio = np.max(np.abs(qdot) / G["vmax"], axis=1)
        applied = np.where((G["sat"] & (ratio > 1.0))[:, None], qdot / np.where(ratio > 1.0, ratio, 1.0)[:, None], qdot)
        r2 = np.max(np.abs(applied) / G["vmax"], axis=1)
        applied = np.where((G["guard_v"] & (r2 > 1.0 + 1e-9))[:, None], applied / r2[:, None], applied)
    dtc = G["dt"][:, None]
    qn = qa + applied * dtc
    gbad = ((qn < G["lo"]) & (applied < 0)) | ((qn > G["hi"]) & (applied > 0))
    guard = go & gbad.any(axis=1)
    stop[guard] = _R["joint_limit"]
    go &= ~guard
    gi = np.flatnonzero(go)
    acc.step(act[gi], sig[gi], err[gi], cond[gi], qdot[gi], applied[gi], tie[gi], G["coarse"][gi])
    lbad = (qn < G["q_min"]) | (qn > G["q_max"])
    lim = go & lbad.any(axis=1)
    stop[lim] = _R["joint_limit"]
    go &= ~lim
    div = go & (err > G["divf"] * e0)
    stop[div] = _R["diverged"]
    go &= ~div
    q[act[go]] = qn[go]
    t[act[go]] += G["dt"][go]
    ended = np.flatnonzero(stop)
    for a in ended:  # once per episode: its outcome in words, like run_loop's
        i, code = act[a], stop[a]
        reason[i] = code
        if code == _R["converged"]:
            detail[i] = f"|e|_2 = {err[a]:.3g}"
        elif code == _R["point_behind_camera"]:
            detail[i] = f"at t = {t[i]:.2f} s"
        elif code == _R["nan"]:
            detail[i] = "non-finite observation" if not finite[a] else "non-finite command"
        elif code == _R["error"]:
            detail[i] = "LinAlgError: SVD did not converge (non-finite task Jacobian)"
        elif code == _R["diverged"]:
            detail[i] = f"|e|_2 = {err[a]:.3g} (initial {e0[a]:.3g})"
        elif guard[a]:
            j = int(np.flatnonzero(gbad[a])[0])
            neg = applied[a, j] < 0
            lim_j = (P["lo"] if neg else P["hi"])[i][j]
            m = P["margin"][i]
            detail[i] = (f"joint {j + 1} at {math.degrees(qa[a, j]):.2f} deg would enter the {math.degrees(m):g} deg "
                         f"margin of its limit ({math.degrees(lim_j + (m if neg else -m)):.1f} deg)")
        else:
            j = int(np.flatnonzero(lbad[a])[0])
            detail[i] = f"joint {j + 1} at {math.degrees(qa[a, j]):.1f} deg"
    return bool(ended.size)


def equilibrium_note(cfg: RunConfig | dict[str, Any]) -> str | None:
    """Why this episode's outcome may be decided by round-off (None for an ordinary start).

    A pure rotation of exactly 180 deg is an equilibrium of the full laws (a
    symmetric error, a ~1e-15 command) and of roll-first mode without the tie
    break (a.e = 0 by symmetry, SPEC section 2); the tie break leaves it
    deterministically. Takes a RunConfig or its dict (any executor's episode).
    """
    d = cfg if isinstance(cfg, dict) else cfg.model_dump(mode="json")
    sc, c = d.get("scenario", {}), d.get("controller", {})
    roll, tilt = sc.get("roll_deg", 180.0), sc.get("tilt_deg", 0.0)
    tr = tuple(sc.get("translation", (0.0, 0.0, 0.0)))
    if not (abs(roll) % 360.0 == 180.0 and tilt == 0.0 and tr == (0.0, 0.0, 0.0)):
        return None
    if c.get("law", "spjasm") in ("spjasm", "spjesm") and c.get("tie_break", {}).get("kappa", 0.05) > 0.0:
        return None
    if c.get("law", "spjasm") not in LAW_CODES:
        return None  # the Table 10 laws have their own features: not this equilibrium
    return "exact 180 deg start: an equilibrium of this law, left only through round-off"


_MODELS: dict[str, Model | str] = {}


def _model_for(cfg: RunConfig) -> Model | str:
    """The driver model of ``cfg`` (built once per driver and robot settings in this process)."""
    import orjson

    from spjctl.driver import make_driver

    key = orjson.dumps([cfg.driver, cfg.robot.model_dump(mode="json"), cfg.camera.kind], option=orjson.OPT_SORT_KEYS)
    k = key.decode()
    if k not in _MODELS:
        drv = make_driver(cfg)
        try:
            _MODELS[k] = driver_model(drv)
        finally:
            drv.close()
    return _MODELS[k]


def run_items_vectorized(items: list[dict[str, Any]], thresholds: list[float]) -> dict[int, dict[str, Any]]:
    """Results of the items that can run vectorized, by index; the others get a ``fallback``
    reason in ``fallbacks`` (returned under the key -1) and are left to the caller."""
    from spjctl.config import ConfigError, validate

    groups: dict[int, tuple[Model, list[tuple[int, RunConfig]]]] = {}
    why: dict[int, str] = {}
    for it in items:
        if it.get("log"):
            why[it["index"]] = "recording (--record) runs through the loop"
            continue
        try:
            cfg = validate(it["config"], f"episode {it['index']}")
            reason = vector_reason(cfg)
            model = _model_for(cfg) if reason is None else reason
        except (ConfigError, Exception) as exc:  # the loop will name it in its own row
            why[it["index"]] = f"{type(exc).__name__}"
            continue
        if isinstance(model, str):
            why[it["index"]] = model
            continue
        groups.setdefault(id(model), (model, []))[1].append((it["index"], cfg))
    out: dict[int, dict[str, Any]] = {}
    for model, members in groups.values():
        try:
            res = run_group([c for _, c in members], model, thresholds)
        except Exception:  # an episode the controller refuses (a bad part Jacobian): find it
            res = []
            for i, c in members:
                try:
                    res += run_group([c], model, thresholds)
                except Exception as exc:  # its own row comes from the loop, which names the error
                    why[i] = f"{type(exc).__name__} in the vectorized setup"
                    res.append({})
        for (i, cfg), r in zip(members, res, strict=True):
            if not r:
                continue
            r.update(index=i, log="", executor="vectorized")
            note = equilibrium_note(cfg)
            if note:
                r["note"] = note
            out[i] = r
    for i, w in why.items():
        out.setdefault(-1, {}).setdefault("fallbacks", {})[i] = w
    return out
