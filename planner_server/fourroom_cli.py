"""``mstt-fourroom``: the Four-room validation of the masked Bellman operator.

Reproduces Figure 3 (section 3.1) and Figure 7(a)(b)(c) (appendix C.1) exactly and
checks every measured gap against Theorem 2 (Eq. 7).  Writes ``results.json`` (every gap,
every bound, the MDPs themselves and the dataset, so anyone can recompute) and
``fig3.png`` / ``fig7.png`` into ``--out``.  The computations live in
:mod:`planner_server.tabular`; this module only orchestrates, saves and plots.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from typing import Dict, List, Optional, Sequence

import numpy as np

from . import tabular as T

FIG3_MASK_PAIR = (1, 1)          # skill a_2 unavailable at s_2: the door s_2 -> s_3
FIG7_P_MIN = (0.95, 0.999)
SENSITIVITY_GAMMAS = (0.5, 0.8, 0.85, 0.9, 0.95, 0.99)
SENSITIVITY_SLIPS = ("uniform", "stay", "other_door")
PAPER_THRESHOLD = 0.01           # appendix C.1: "all the gaps are close to 0 (< 0.01)"
ROUND_TOL = 1e-12                # float slack when comparing a gap with a bound


def converged_K(gamma: float, tol: float = 1e-12) -> int:
    """Iterations after which the initial error ``gamma^K / (1 - gamma)`` is below tol."""
    return int(math.ceil(math.log(tol * (1 - gamma)) / math.log(gamma)))


def _l(x) -> list:
    return np.asarray(x).tolist()


def _summary(res: Dict[str, np.ndarray]) -> Dict[str, float]:
    return {
        "max_gap_V_K": float(res["gap_V_K"].max()),
        "max_gap_policy": float(res["gap_policy"].max()),
        "max_gap_Q": float(res["gap_Q"].max()),
        "n_policy_gap_nonzero": int((res["gap_policy"] > 1e-9).sum()),
        "bound_eq7": float(res["bound_eq7"].max()),
        "bound_V_K": float(res["bound_V_K"].max()),
        "bound_Q": float(res["bound_Q"].max()),
    }


def _within(res: Dict[str, np.ndarray]) -> Dict[str, bool]:
    return {
        "policy_gap_le_eq7": bool(np.all(res["gap_policy"] <= res["bound_eq7"] + ROUND_TOL)),
        "V_K_gap_le_eq7": bool(np.all(res["gap_V_K"] <= res["bound_eq7"] + ROUND_TOL)),
        "V_K_gap_le_corollary": bool(np.all(res["gap_V_K"] <= res["bound_V_K"] + ROUND_TOL)),
        "Q_gap_le_eq43": bool(np.all(res["gap_Q"] <= res["bound_Q"] + ROUND_TOL)),
    }


def run_fig3(gamma: float, K: int, Q0: np.ndarray, slip: str, n_points: int = 51) -> Dict:
    p_grid = np.linspace(0.5, 1.0, n_points)
    P = np.stack([T.fourroom_mdp(p, slip)[0] for p in p_grid])
    r = T.fourroom_mdp(0.9, slip)[1]
    m = np.ones((T.N_ROOMS, T.N_SKILLS), dtype=int)
    m[FIG3_MASK_PAIR] = 0
    B = T.blocking_from_mask(m)
    assert np.all(T.mask_from_blocking(P, B) == m), "mask and blocking must correspond"
    res = T.evaluate_masked(P, r, B, gamma, K, Q0, m=m)
    return {
        "mask": _l(m), "mask_id": int(T.mask_to_id(m)), "blocking": _l(B),
        "description": "skill a_2 unavailable at s_2 (door s_2 -> s_3 blocked)",
        "p_min": _l(p_grid),
        "V_K_s1": _l(res["V_K"][:, 0]), "V_star_s1": _l(res["V_star"][:, 0]),
        "V_pi_s1": _l(res["V_pi"][:, 0]),
        "V_K": _l(res["V_K"]), "V_star": _l(res["V_star"]), "V_pi": _l(res["V_pi"]),
        "gap_V_K": _l(res["gap_V_K"]), "gap_policy": _l(res["gap_policy"]),
        "gap_Q": _l(res["gap_Q"]),
        "bound_eq7": _l(res["bound_eq7"]), "bound_V_K": _l(res["bound_V_K"]),
        "bound_Q": _l(res["bound_Q"]),
        "within_bounds": _within(res),
    }


def run_fig7ab(p_min: float, gamma: float, K: int, Q0: np.ndarray, slip: str):
    ids = T.nontrivial_mask_ids()
    m = T.mask_from_id(ids)
    B = T.blocking_from_mask(m)
    P, r = T.fourroom_mdp(p_min, slip)
    assert np.all(T.mask_from_blocking(P, B) == m), "mask and blocking must correspond"
    res = T.evaluate_masked(P, r, B, gamma, K, Q0, m=m)
    PB, rB = T.blocked_mdp(P, r, B)
    ties = np.array([T.tied_policy_gaps(res["Q_K"][i], m[i], PB[i], rB, res["V_star"][i], gamma)
                     for i in range(len(ids))])
    out = {
        "p_min": p_min, "mask_ids": _l(ids),
        "gap_V_K": _l(res["gap_V_K"]), "gap_policy": _l(res["gap_policy"]),
        "gap_Q": _l(res["gap_Q"]),
        "bound_eq7": float(res["bound_eq7"][0]), "bound_V_K": float(res["bound_V_K"][0]),
        "bound_Q": float(res["bound_Q"][0]),
        "tie_break_gap_min": _l(ties[:, 0]), "tie_break_gap_max": _l(ties[:, 1]),
        "n_tie_consistent_policies": _l(ties[:, 2].astype(int)),
        "summary": _summary(res),
        "within_bounds": _within(res),
    }
    out["summary"].update({
        "max_tie_break_gap_min": float(ties[:, 0].max()),
        "max_tie_break_gap_max": float(ties[:, 1].max()),
        "n_masks_with_ties": int((ties[:, 2] > 1).sum()),
        "n_V_K_gap_below_0.01": int((res["gap_V_K"] < PAPER_THRESHOLD).sum()),
        "n_policy_gap_below_0.01": int((res["gap_policy"] < PAPER_THRESHOLD).sum()),
    })
    return out, res


def run_fig7c(gamma: float, K: int, Q0: np.ndarray, slip: str, seed: int, n_data: int,
              exact: Dict[str, np.ndarray], p_min: float = FIG7_P_MIN[0],
              masks_per_round: int = 32) -> Dict:
    rng = np.random.default_rng([seed, 7])
    P, r = T.fourroom_mdp(p_min, slip)
    data = T.random_policy_dataset(P, r, n_data, rng)
    S, A = T.N_ROOMS, T.N_SKILLS
    n_masks = 2 ** (S * A)
    rounds = int(math.ceil(1.25 * converged_K(gamma, 1e-10) * n_masks / masks_per_round))
    Q, updates = T.fit_mask_conditioned_q(data, S, A, gamma, rounds, masks_per_round, rng, Q0)
    ids = T.nontrivial_mask_ids()
    m = T.mask_from_id(ids)
    B = T.blocking_from_mask(m)
    PB, rB = T.blocked_mdp(P, r, B)
    Q_star, V_star = exact["Q_star"], exact["V_star"]
    Qm = Q[ids]
    pi = T.greedy_masked_policy(Qm, m)
    V_pi = T.policy_evaluation(PB, rB, T.extend_policy(pi), gamma)
    gap = np.max(np.abs(V_pi - V_star), axis=-1)
    f_err = np.max(np.abs(T.extend_to_sink(Qm) - Q_star), axis=(-2, -1))
    l3 = np.array([T.lemma3_bound(e, gamma, p_min) for e in f_err])
    # Fixed-point residual of the learned table under the empirical masked operator
    # (computable from the data alone): how converged the offline learner is.
    counts = np.zeros((S, A, S))
    np.add.at(counts, (data["s"], data["a"], data["s_next"]), 1.0)
    P_hat = counts / np.maximum(counts.sum(-1, keepdims=True), 1.0)
    resid = np.max(np.abs(T.masked_bellman(Qm, P_hat, r, m, gamma) - Qm), axis=(-2, -1))
    # Is the learned policy one of the tie-breakings of the exact masked greedy policy?
    QK, avail = exact["Q_K"], m != 0
    best = np.where(avail, QK, -np.inf).max(-1, keepdims=True)
    tie_set = avail & (QK >= best - T.TIE_TOL)
    chosen = pi > 0.5
    consistent = np.all(np.where(avail.any(-1), (chosen & tie_set).any(-1), True), axis=-1)
    return {
        "p_min": p_min, "n_interactions": n_data, "behaviour_policy": "uniform random",
        "dataset": {k: _l(v) for k, v in data.items()},
        "transition_counts": _l(counts.astype(int)),
        "learner": {"kind": "tabular mask-conditioned Q(m, s, a), full-dataset masked Bellman "
                            "updates, masks drawn uniformly from all 256",
                    "rounds": rounds, "masks_per_round": masks_per_round,
                    "updates_per_mask_min": int(updates.min()),
                    "updates_per_mask_max": int(updates.max()),
                    "max_empirical_residual": float(resid.max())},
        "mask_ids": _l(ids),
        "gap_policy": _l(gap), "Q_error": _l(f_err), "bound_lemma3": _l(l3),
        "policy_is_a_tie_breaking_of_exact": _l(consistent),
        "summary": {"max_gap_policy": float(gap.max()),
                    "n_policy_gap_nonzero": int((gap > 1e-9).sum()),
                    "max_Q_error": float(f_err.max()),
                    "min_bound_lemma3": float(l3.min()),
                    "n_policy_consistent_with_exact": int(consistent.sum())},
        "within_bounds": {"policy_gap_le_lemma3": bool(np.all(gap <= l3 + ROUND_TOL))},
    }


def run_sensitivity(Q0_seed: int, p_min: float = FIG7_P_MIN[1]) -> List[Dict]:
    ids = T.nontrivial_mask_ids()
    m = T.mask_from_id(ids)
    B = T.blocking_from_mask(m)
    rows = []
    for slip in SENSITIVITY_SLIPS:
        P, r = T.fourroom_mdp(p_min, slip)
        for g in SENSITIVITY_GAMMAS:
            K = converged_K(g)
            Q0 = np.random.default_rng(Q0_seed).uniform(0, 1 / (1 - g), (T.N_ROOMS, T.N_SKILLS))
            res = T.evaluate_masked(P, r, B, g, K, Q0, m=m)
            row = {"slip": slip, "gamma": g, "K": K, "p_min": p_min}
            row.update(_summary(res))
            row["all_within_eq7"] = bool(np.all(res["gap_policy"] <= res["bound_eq7"] + ROUND_TOL)
                                         and np.all(res["gap_V_K"] <= res["bound_eq7"] + ROUND_TOL))
            rows.append(row)
    return rows


def plot_fig3(fig3: Dict, path: str, gamma: float, K: int) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = np.asarray(fig3["p_min"])
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    ax[0].plot(p, fig3["V_K_s1"], "o-", ms=3, label=r"Est. $V_K(s_1) = (\mathcal{V}^m Q^K)(s_1)$")
    ax[0].plot(p, fig3["V_star_s1"], "k--", label=r"Optimal $V^*_{M_B}(s_1)$")
    ax[0].plot(p, fig3["V_pi_s1"], ":", color="tab:green", lw=2,
               label=r"$V^{\pi_m^K}_{M_B}(s_1)$ (masked policy)")
    ax[0].set_xlabel(r"$p_{\min}$")
    ax[0].set_ylabel("value at $s_1$")
    ax[0].set_title("(a) value at $s_1$, skill $a_2$ blocked at $s_2$")
    ax[0].legend(fontsize=8)
    ax[1].plot(p, fig3["gap_V_K"], "o-", ms=3, label=r"$\|V_K - V^*_{M_B}\|_\infty$")
    ax[1].plot(p, fig3["gap_policy"], "s-", ms=3,
               label=r"$\|V^{\pi_m^K}_{M_B} - V^*_{M_B}\|_\infty$")
    ax[1].set_xlabel(r"$p_{\min}$")
    ax[1].set_ylabel(r"$\ell_\infty$ gap")
    i95 = int(np.argmin(np.abs(p - 0.95)))
    ax[1].set_title(rf"(b) $\ell_\infty$ gap (Eq. 7 bound {fig3['bound_eq7'][i95]:.4g} at "
                    rf"$p_{{\min}}=0.95$: off scale)", fontsize=10)
    ax[1].legend(fontsize=8)
    fig.suptitle(rf"Four-room, goal $s_3$, $\gamma={gamma}$, $K={K}$", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_fig7(f95: Dict, f999: Dict, f7c: Dict, path: str, gamma: float) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ids = np.asarray(f95["mask_ids"])
    fig, ax = plt.subplots(3, 1, figsize=(11, 8.5), sharex=True)
    panels = [
        ("gap_V_K", r"(a) $\|V_K - V^*_{M_B}\|_\infty$", f95, f999),
        ("gap_policy", r"(b) $\|V^{\pi_m^K}_{M_B} - V^*_{M_B}\|_\infty$", f95, f999),
        ("gap_policy", r"(c) learned from 1,000 random interactions: "
                       r"$\|V^{\pi}_{M_B} - V^*_{M_B}\|_\infty$", f7c, None),
    ]
    for a, (key, title, main, extra) in zip(ax, panels):
        y = np.asarray(main[key])
        a.bar(ids, y, width=1.0, color="tab:blue", label=rf"$p_{{\min}}={main['p_min']}$")
        if extra is not None:
            a.plot(ids, extra[key], ".", color="tab:red", ms=3,
                   label=rf"$p_{{\min}}={extra['p_min']}$ (max {np.max(extra[key]):.4g})")
        a.axhline(PAPER_THRESHOLD, color="gray", lw=0.8, ls="--", label="0.01")
        a.set_title(f"{title}   (max {y.max():.4g})", fontsize=10)
        a.set_ylabel(r"$\ell_\infty$ gap")
        a.legend(fontsize=8, loc="upper left")
    ax[-1].set_xlabel("mask id (bit 2s+a = m(s,a); 255 = all available, excluded)")
    ax[-1].set_xlim(-1, 255)
    fig.suptitle(rf"Four-room, all 255 masks, $\gamma={gamma}$; Eq. 7 bound at "
                 rf"$p_{{\min}}=0.95$: {f95['bound_eq7']:.4g}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mstt-fourroom", description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--gamma", type=float, default=0.9, help="discount (default 0.9)")
    ap.add_argument("--K", type=int, default=400, help="masked Bellman iterations (default 400)")
    ap.add_argument("--seed", type=int, default=0, help="seed for Q_0 and the dataset")
    ap.add_argument("--slip", default="uniform", choices=list(SENSITIVITY_SLIPS),
                    help="where a skill goes when it misses (default uniform)")
    ap.add_argument("--n-data", type=int, default=1000, help="random interactions for Fig 7(c)")
    ap.add_argument("--no-sensitivity", action="store_true",
                    help="skip the gamma x slip table at p_min=0.999")
    return ap


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    t0 = time.time()
    g, K = args.gamma, args.K
    if not 0.0 < g < 1.0:
        raise SystemExit("--gamma must be in (0, 1)")
    os.makedirs(args.out, exist_ok=True)
    Q0 = np.random.default_rng(args.seed).uniform(0.0, 1.0 / (1.0 - g), (T.N_ROOMS, T.N_SKILLS))

    fig3 = run_fig3(g, K, Q0, args.slip)
    fig7 = {}
    raw = {}
    for p in FIG7_P_MIN:
        fig7[str(p)], raw[p] = run_fig7ab(p, g, K, Q0, args.slip)
    fig7c = run_fig7c(g, K, Q0, args.slip, args.seed, args.n_data, raw[FIG7_P_MIN[0]])
    sens = [] if args.no_sensitivity else run_sensitivity(args.seed)

    mdp = {"states": list(T.ROOM_NAMES) + ["s_bot (sink)"], "sink_index": T.N_ROOMS,
           "actions": list(T.SKILL_NAMES), "goal_room": T.ROOM_NAMES[T.GOAL_ROOM],
           "layout": "s_1 top-left, s_2 top-right, s_3 bottom-right, s_4 bottom-left",
           "intended_successor": _l(T.intended_successors()),
           "reward": _l(T.fourroom_mdp(0.9, args.slip)[1]),
           "reward_with_sink": _l(np.append(T.fourroom_mdp(0.9, args.slip)[1], 0.0)),
           "gamma": g, "slip": args.slip, "slip_weights": _l(T.slip_weights(args.slip)),
           "P_source": {str(p): _l(T.fourroom_mdp(p, args.slip)[0]) for p in FIG7_P_MIN},
           "mask_id_convention": "bit i = 2*s + a of the id is m(s, a); 1 = available",
           "blocking_from_mask": "B[s, s_d(s,a)] = 0 iff m(s,a) = 0, all other entries 1",
           "P_B_fig3_mask_p0.95": _l(T.blocked_mdp(T.fourroom_mdp(0.95, args.slip)[0],
                                                   T.fourroom_mdp(0.95, args.slip)[1],
                                                   np.asarray(fig3["blocking"]))[0])}
    within = {"fig3": fig3["within_bounds"],
              **{f"fig7_p{p}": fig7[str(p)]["within_bounds"] for p in FIG7_P_MIN},
              "fig7c": fig7c["within_bounds"]}
    all_ok = all(v for d in within.values() for v in d.values())
    elapsed = time.time() - t0
    results = {
        "config": {"gamma": g, "K": K, "seed": args.seed, "slip": args.slip,
                   "Q0": _l(Q0), "Q0_rule": "uniform in [0, 1/(1-gamma)] per entry, seeded",
                   "tie_breaking": f"lowest action index among available actions within "
                                   f"{T.TIE_TOL:g} of the best",
                   "no_available_action": "uniform random over all actions, evaluated exactly",
                   "V_K_at_sink": 0.0, "fig7_p_min": list(FIG7_P_MIN)},
        "mdp": mdp,
        "fig3": fig3,
        "fig7": fig7,
        "fig7c": fig7c,
        "sensitivity_p0.999": sens,
        "within_bounds": within,
        "all_within_bounds": all_ok,
        "runtime_s": elapsed,
    }
    with open(os.path.join(args.out, "results.json"), "w") as fh:
        json.dump(results, fh, indent=1)
    plot_fig3(fig3, os.path.join(args.out, "fig3.png"), g, K)
    plot_fig7(fig7["0.95"], fig7["0.999"], fig7c, os.path.join(args.out, "fig7.png"), g)

    print(f"Four-room masked Bellman validation  gamma={g}  K={K}  slip={args.slip}  seed={args.seed}")
    print(f"{'case':<26}{'max |V_K-V*|':>14}{'max |V^pi-V*|':>15}{'Eq.7 bound':>12}{'nonzero pi':>11}")
    i_95 = int(np.argmin(np.abs(np.asarray(fig3["p_min"]) - 0.95)))
    print(f"{'Fig 3  p_min=0.95':<26}{fig3['gap_V_K'][i_95]:>14.6g}{fig3['gap_policy'][i_95]:>15.3g}"
          f"{fig3['bound_eq7'][i_95]:>12.5g}{'':>11}")
    for p in FIG7_P_MIN:
        s = fig7[str(p)]["summary"]
        print(f"{'Fig 7ab p_min=' + str(p):<26}{s['max_gap_V_K']:>14.6g}{s['max_gap_policy']:>15.6g}"
              f"{s['bound_eq7']:>12.5g}{s['n_policy_gap_nonzero']:>11d}")
    s = fig7c["summary"]
    print(f"{'Fig 7c (learned) 0.95':<26}{'':>14}{s['max_gap_policy']:>15.6g}"
          f"{'L3 ' + format(s['min_bound_lemma3'], '.4g'):>12}{s['n_policy_gap_nonzero']:>11d}")
    print(f"best tie-breaking gap (max over masks): p=0.95 "
          f"{fig7['0.95']['summary']['max_tie_break_gap_min']:.2g}, worst "
          f"{fig7['0.95']['summary']['max_tie_break_gap_max']:.4g}")
    print(f"all gaps within their bounds: {all_ok}   ({elapsed:.1f}s) -> {args.out}")
    return 0 if all_ok else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
