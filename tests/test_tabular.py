"""Exact checks of the tabular masked Bellman operator (paper section 3, appendix A, C.1)."""
import json

import numpy as np
import pytest

from planner_server import fourroom_cli
from planner_server import tabular as T

GAMMA = 0.9


def fig3_mask():
    m = np.ones((4, 2), dtype=int)
    m[1, 1] = 0  # skill a_2 unavailable at s_2: door s_2 -> s_3
    return m


def all_masks():
    ids = T.nontrivial_mask_ids()
    m = T.mask_from_id(ids)
    return ids, m, T.blocking_from_mask(m)


# --------------------------------------------------------------------------- structure

def test_fourroom_structure():
    P, r = T.fourroom_mdp(0.95)
    assert P.shape == (4, 2, 4)
    np.testing.assert_allclose(P.sum(-1), 1.0, atol=1e-15)
    assert T.p_min_of(P) == pytest.approx(0.95, abs=1e-15)
    succ = T.intended_successors()
    # each room has two distinct neighbours, never itself, never the diagonal room
    for s in range(4):
        assert set(succ[s]) == {(s + 1) % 4, (s + 3) % 4}
    assert succ[1, 1] == 2  # a_2 at s_2 goes to s_3 (Figure 1(c) door)
    np.testing.assert_array_equal(r, [0, 0, 1, 0])
    # uniform slip: the 5% miss is split over the three other rooms
    np.testing.assert_allclose(P[0, 1], [0.05 / 3, 0.95, 0.05 / 3, 0.05 / 3], atol=1e-15)
    Ps, _ = T.fourroom_mdp(0.9, "stay")
    np.testing.assert_allclose(Ps[0, 1], [0.1, 0.9, 0.0, 0.0], atol=1e-15)
    Po, _ = T.fourroom_mdp(0.9, "other_door")
    np.testing.assert_allclose(Po[0, 1], [0.0, 0.9, 0.0, 0.1], atol=1e-15)


def test_mask_and_blocking_correspond_one_to_one():
    ids = np.arange(256)
    m = T.mask_from_id(ids)
    np.testing.assert_array_equal(T.mask_to_id(m), ids)
    B = T.blocking_from_mask(m)
    assert len({b.tobytes() for b in B}) == 256
    for slip in ("uniform", "stay", "other_door"):
        P, _ = T.fourroom_mdp(0.95, slip)
        np.testing.assert_array_equal(T.mask_from_blocking(P, B), m)
    # blocked entries are exactly the intended doors of the masked pairs
    np.testing.assert_array_equal(T.blocking_from_mask(fig3_mask()),
                                  [[1, 1, 1, 1], [1, 1, 0, 1], [1, 1, 1, 1], [1, 1, 1, 1]])
    assert len(T.nontrivial_mask_ids()) == 255 and 255 not in T.nontrivial_mask_ids()


def test_mask_from_blocking_blocks_only_on_most_likely_successor():
    P, _ = T.fourroom_mdp(0.95)
    B = np.ones((4, 4), dtype=int)
    B[0, 2] = 0  # s_1 -> s_3 is a slip-only transition: no skill is masked for it
    np.testing.assert_array_equal(T.mask_from_blocking(P, B), np.ones((4, 2)))
    # an exact argmax tie (p_min=0.5, other_door slip) masks the pair if either is blocked
    Pt, _ = T.fourroom_mdp(0.5, "other_door")
    B = np.ones((4, 4), dtype=int)
    B[0, 3] = 0
    m = T.mask_from_blocking(Pt, B)
    np.testing.assert_array_equal(m[0], [0, 0])


def test_blocked_mdp_hand_values():
    P, r = T.fourroom_mdp(0.95)
    PB, rB = T.blocked_mdp(P, r, T.blocking_from_mask(fig3_mask()))
    assert PB.shape == (5, 2, 5)
    np.testing.assert_allclose(PB.sum(-1), 1.0, atol=1e-15)
    np.testing.assert_array_equal(PB[4, :, 4], [1.0, 1.0])
    np.testing.assert_array_equal(rB, [0, 0, 1, 0, 0])
    assert PB[1, 1, 4] == pytest.approx(0.95)          # intended door blocked
    assert PB[1, 0, 4] == pytest.approx(0.05 / 3)      # a_1 at s_2 slips into s_3
    assert PB[1, 0, 2] == 0.0
    assert PB[0, 1, 4] == 0.0                          # other rooms untouched
    np.testing.assert_array_equal(PB[[0, 2, 3], :, :4], P[[0, 2, 3]])


# --------------------------------------------------------------------------- operator

def test_masked_operator_definition():
    rng = np.random.default_rng(1)
    P, r = T.fourroom_mdp(0.9)
    Q = rng.uniform(0, 10, (4, 2))
    # all-ones mask: the ordinary Bellman optimality operator
    np.testing.assert_allclose(T.masked_bellman(Q, P, r, np.ones((4, 2)), GAMMA),
                               T.bellman_optimal(Q, P, r, GAMMA), atol=1e-14)
    m = fig3_mask()
    m[3] = 0  # s_4: no skill available
    TQ = T.masked_bellman(Q, P, r, m, GAMMA)
    V = T.masked_value(Q, m, r)
    assert V[3] == r[3]                                  # Eq. 6, "otherwise" branch
    assert V[1] == Q[1, 0]                               # max over available only
    assert TQ[1, 1] == r[1] and np.all(TQ[3] == r[3])   # masked pairs keep r(s)
    assert TQ[0, 0] == pytest.approx(r[0] + GAMMA * P[0, 0] @ V)


def test_lemma2_contraction_random_pairs():
    rng = np.random.default_rng(2)
    worst = 0.0
    for _ in range(300):
        S, A = rng.integers(2, 7), rng.integers(1, 4)
        gamma = rng.uniform(0.05, 0.995)
        P = rng.dirichlet(np.full(S, rng.uniform(0.1, 2.0)), size=(S, A))
        r = rng.uniform(0, 1, S)
        m = (rng.random((S, A)) < rng.uniform(0.2, 1.0)).astype(int)
        scale = 10.0 ** rng.uniform(-3, 2)
        f = rng.uniform(0, scale, (S, A))
        g = f + rng.normal(0, scale, (S, A)) * (rng.random((S, A)) < 0.5)
        g = np.abs(g)
        d = np.max(np.abs(f - g))
        dT = np.max(np.abs(T.masked_bellman(f, P, r, m, gamma) - T.masked_bellman(g, P, r, m, gamma)))
        assert dT <= gamma * d * (1 + 1e-12) + 1e-15
        if d > 0:
            worst = max(worst, dT / (gamma * d))
    assert worst > 0.9  # the modulus gamma is (nearly) attained: the check is not slack


def test_value_iteration_is_optimal():
    rng = np.random.default_rng(3)
    P, r = T.fourroom_mdp(0.8)
    ids, m, B = all_masks()
    PB, rB = T.blocked_mdp(P, r, B)
    Q, V = T.value_iteration(PB, rB, GAMMA)
    np.testing.assert_allclose(T.bellman_optimal(Q, PB, rB, GAMMA), Q, atol=1e-12)
    assert np.all(V[:, 4] == 0.0)
    for _ in range(20):  # no stochastic policy beats V*
        pi = rng.dirichlet(np.ones(2), size=(len(ids), 5))
        assert np.all(T.policy_evaluation(PB, rB, pi, GAMMA) <= V + 1e-12)


def test_policy_evaluation_matches_series():
    rng = np.random.default_rng(4)
    P = rng.dirichlet(np.ones(3), size=(3, 2))
    r = rng.uniform(0, 1, 3)
    pi = rng.dirichlet(np.ones(2), size=3)
    P_pi = np.einsum("sa,sat->st", pi, P)
    V, term = np.zeros(3), r.copy()
    for _ in range(600):
        V += term
        term = 0.8 * P_pi @ term
    np.testing.assert_allclose(T.policy_evaluation(P, r, pi, 0.8), V, atol=1e-12)


def test_greedy_tie_breaking_and_no_action_case():
    Q = np.array([[1.0, 1.0 + 1e-12], [2.0, 3.0], [5.0, 0.0]])
    m = np.array([[1, 1], [1, 0], [0, 0]])
    pi = T.greedy_masked_policy(Q, m)
    np.testing.assert_array_equal(pi, [[1, 0], [1, 0], [0.5, 0.5]])
    pi2 = T.greedy_masked_policy(Q, np.ones((3, 2)))
    np.testing.assert_array_equal(pi2, [[1, 0], [0, 1], [1, 0]])


# --------------------------------------------------------------------------- hand-checked cases

def test_deterministic_case_equals_blocked_optimum_closed_form():
    """p_min = 1: the masked operator is exact.  Door s_2 -> s_3 blocked, goal s_3:
    V* = (g^2, g^3, 1, g) / (1 - g^2) (s_3 <-> s_4 oscillation, s_2 goes back to s_1)."""
    g = GAMMA
    P, r = T.fourroom_mdp(1.0)
    m = fig3_mask()
    Q0 = np.random.default_rng(5).uniform(0, 1 / (1 - g), (4, 2))
    res = T.evaluate_masked(P, r, T.blocking_from_mask(m), g, 400, Q0, m=m)
    closed = np.array([g ** 2, g ** 3, 1.0, g, 0.0]) / (1 - g ** 2)
    np.testing.assert_allclose(res["V_star"], closed, rtol=0, atol=1e-13)
    np.testing.assert_allclose(res["V_K"], closed, rtol=0, atol=1e-13)
    np.testing.assert_allclose(res["V_pi"], closed, rtol=0, atol=1e-13)
    # and for every one of the 255 masks
    ids, ms, B = all_masks()
    res = T.evaluate_masked(P, r, B, g, 400, Q0, m=ms)
    assert res["gap_V_K"].max() < 1e-12 and res["gap_policy"].max() < 1e-12
    assert res["gap_Q"].max() < 1e-12


def test_all_blocked_mask_closed_form():
    """Every door blocked (mask id 0), uniform slip c = (1-q)/3: from any room the agent
    stays w.p. c, reaches the diagonal room w.p. c and the sink otherwise, whatever it
    does.  V*(s_3) = (1 - g c)/(1 - 2 g c), V*(s_1) = g c/(1 - 2 g c), V*(s_2)=V*(s_4)=0,
    and V_K = r (no available action), so |V_K - V*| = g c/(1 - 2 g c)."""
    g, q = GAMMA, 0.95
    c = (1 - q) / 3
    P, r = T.fourroom_mdp(q)
    m = T.mask_from_id(0)
    Q0 = np.full((4, 2), 3.0)
    res = T.evaluate_masked(P, r, T.blocking_from_mask(m), g, 50, Q0, m=m)
    want = np.array([g * c, 0.0, 1 - g * c, 0.0, 0.0]) / (1 - 2 * g * c)
    np.testing.assert_allclose(res["V_star"], want, atol=1e-14)
    np.testing.assert_allclose(res["V_pi"], want, atol=1e-14)   # uniform policy, exact
    np.testing.assert_allclose(res["V_K"], [0, 0, 1, 0, 0], atol=0)
    assert res["gap_V_K"] == pytest.approx(g * c / (1 - 2 * g * c), abs=1e-14)


def test_bound_formulas_hand_values():
    assert T.theorem2_bound(0.9, 10 ** 6, 0.95) == pytest.approx(171.45, rel=1e-12)
    assert T.theorem2_bound(0.9, 0, 1.0) == pytest.approx(200.0)
    assert T.theorem2_bound(0.5, 1, 0.9) == pytest.approx(2 * 0.5 / 0.25 + (2 * 0.5 * 1.5 * 0.5 + 0.5 * 0.25) / 0.125 * 0.1)
    for g, K, p in [(0.3, 0, 0.6), (0.9, 5, 0.95), (0.99, 1000, 0.999)]:
        assert T.value_estimate_bound(g, K, p) <= T.theorem2_bound(g, K, p)
        assert T.lemma3_bound(T.q_error_bound(g, K, p), g, p) == pytest.approx(T.theorem2_bound(g, K, p))


def test_fig3_gap_vanishes_as_p_min_goes_to_one():
    Q0 = np.random.default_rng(0).uniform(0, 1 / (1 - GAMMA), (4, 2))
    fig3 = fourroom_cli.run_fig3(GAMMA, 400, Q0, "uniform", n_points=11)
    gap = np.asarray(fig3["gap_V_K"])
    assert np.all(np.diff(gap) < 0) and gap[0] > 0.5 and gap[-1] < 1e-12
    assert np.max(fig3["gap_policy"]) < 1e-12  # the masked policy is optimal here
    assert all(fig3["within_bounds"].values())


# --------------------------------------------------------------------------- Theorem 2

def random_mdps(rng, n, S, A, p_min):
    """n random MDPs with a designated most likely successor of probability >= p_min
    (exactly p_min for one pair), Dirichlet slips, random rewards and blockings."""
    P = np.zeros((n, S, A, S))
    for k in range(n):
        q = rng.uniform(p_min, 1.0, (S, A))
        q[rng.integers(S), rng.integers(A)] = p_min
        for s in range(S):
            for a in range(A):
                d = rng.integers(S)
                slip = rng.dirichlet(np.full(S - 1, rng.uniform(0.05, 3.0)))
                P[k, s, a, np.arange(S) != d] = (1 - q[s, a]) * slip
                P[k, s, a, d] = q[s, a]
    B = (rng.random((n, S, S)) > rng.uniform(0.0, 0.6, (n, 1, 1))).astype(int)
    r = rng.uniform(0, 1, S) * (rng.random(S) < 0.7)
    return P, r, B


@pytest.mark.parametrize("case", range(12))
def test_theorem2_bound_never_exceeded_random_mdps(case):
    rng = np.random.default_rng(100 + case)
    S, A = int(rng.integers(3, 7)), int(rng.integers(2, 4))
    gamma = float(rng.choice([0.3, 0.6, 0.8, 0.9, 0.95]))
    K = int(rng.choice([0, 1, 2, 5, 20, 200]))
    p_min = float(rng.choice([0.55, 0.7, 0.9, 0.99, 1.0]))
    P, r, B = random_mdps(rng, 40, S, A, p_min)
    kind = case % 3  # Q0: random, all zero, all 1/(1-gamma)
    Q0 = [rng.uniform(0, 1 / (1 - gamma), (S, A)), np.zeros((S, A)),
          np.full((S, A), 1 / (1 - gamma))][kind]
    res = T.evaluate_masked(P, r, B, gamma, K, Q0)
    np.testing.assert_allclose(res["p_min"], p_min, atol=1e-12)
    tol = 1e-10
    assert np.all(res["gap_policy"] <= res["bound_eq7"] + tol)            # Eq. 7
    assert np.all(res["gap_V_K"] <= res["bound_V_K"] + tol)               # corollary
    assert np.all(res["gap_Q"] <= res["bound_Q"] + tol)                   # Eq. 43 + 54
    f_err = res["gap_Q"]
    assert np.all(res["gap_policy"] <= [T.lemma3_bound(e, gamma, p_min) + tol for e in f_err])
    # Lemma 1 and Eq. (54) at Q*, the tighter intermediate steps of the proof
    m = res["mask"]
    Qs = res["Q_star"][..., :S, :]
    Vs = res["V_star"][..., :S]
    lem1 = np.max(np.abs(T.masked_value(Qs, m, r) - Vs), axis=-1)
    assert np.all(lem1 <= T.lemma1_bound(gamma, p_min) + tol)
    TmQ = T.masked_bellman(Qs, P, r, m, gamma)
    e54 = np.max(np.abs(TmQ - Qs), axis=(-2, -1))
    assert np.all(e54 <= gamma * (1 + gamma) / (1 - gamma) * (1 - p_min) + tol)


def test_theorem2_bound_fourroom_random_slips():
    """All 255 Four-room masks with random per-pair success probabilities and Dirichlet
    slip distributions; also the Figure 7 settings."""
    rng = np.random.default_rng(7)
    ids, m, B = all_masks()
    for gamma, p_min in [(0.5, 0.6), (0.9, 0.95), (0.95, 0.999), (0.8, 0.75)]:
        q = rng.uniform(p_min, 1.0, (4, 2))
        q[rng.integers(4), rng.integers(2)] = p_min
        succ = T.intended_successors()
        w = rng.dirichlet(np.ones(3) * 0.5, size=(4, 2))
        slip = np.zeros((4, 2, 4))
        for s in range(4):
            for a in range(2):
                slip[s, a, np.arange(4) != succ[s, a]] = w[s, a]
        P, r = T.fourroom_mdp(q, slip)
        K = int(rng.integers(1, 60))
        Q0 = rng.uniform(0, 1 / (1 - gamma), (4, 2))
        assert np.all(T.mask_from_blocking(P, B) == m)
        res = T.evaluate_masked(P, r, B, gamma, K, Q0, m=m)
        assert np.all(res["gap_policy"] <= res["bound_eq7"] + 1e-10)
        assert np.all(res["gap_V_K"] <= res["bound_V_K"] + 1e-10)
        assert np.all(res["gap_Q"] <= res["bound_Q"] + 1e-10)


def test_tie_breaking_explains_policy_gaps():
    """Appendix C.1 blames non-zero Fig. 7(b) gaps on tie-breaking: with the best choice
    among tied actions every mask is solved exactly; our fixed rule is one such choice."""
    Q0 = np.random.default_rng(0).uniform(0, 1 / (1 - GAMMA), (4, 2))
    P, r = T.fourroom_mdp(0.95)
    ids, m, B = all_masks()
    res = T.evaluate_masked(P, r, B, GAMMA, 300, Q0, m=m)
    PB, rB = T.blocked_mdp(P, r, B)
    worst_best = 0.0
    for i in np.flatnonzero(res["gap_policy"] > 1e-9):
        lo, hi, n = T.tied_policy_gaps(res["Q_K"][i], m[i], PB[i], rB, res["V_star"][i], GAMMA)
        assert n > 1 and lo - 1e-12 <= res["gap_policy"][i] <= hi + 1e-12
        worst_best = max(worst_best, lo)
    assert worst_best < 1e-12
    assert res["gap_policy"].max() > 0.2  # some tie does matter at p_min = 0.95


# --------------------------------------------------------------------------- Figure 7(c)

def test_offline_learner_converges_to_empirical_masked_fixed_point():
    rng = np.random.default_rng(8)
    P, r = T.fourroom_mdp(0.95)
    data = T.random_policy_dataset(P, r, 1000, rng)
    assert len(data["s"]) == 1000 and np.all(data["s"][1:] == data["s_next"][:-1])
    Q0 = rng.uniform(0, 10, (4, 2))
    Q, upd = T.fit_mask_conditioned_q(data, 4, 2, GAMMA, rounds=2000, masks_per_round=32,
                                      rng=rng, Q0=Q0)
    assert upd.min() >= 200 and upd.sum() == 2000 * 32
    counts = np.zeros((4, 2, 4))
    np.add.at(counts, (data["s"], data["a"], data["s_next"]), 1)
    P_hat = counts / counts.sum(-1, keepdims=True)
    m = T.mask_from_id(np.arange(256))
    exact = T.iterate_masked_bellman(Q0, P_hat, r, m, GAMMA, 400)
    np.testing.assert_allclose(Q, exact, atol=1e-7)


def test_offline_learner_deterministic_data_solves_every_mask():
    rng = np.random.default_rng(9)
    P, r = T.fourroom_mdp(1.0)
    data = T.random_policy_dataset(P, r, 1000, rng)
    Q, _ = T.fit_mask_conditioned_q(data, 4, 2, GAMMA, 2000, 32, rng)
    ids, m, B = all_masks()
    PB, rB = T.blocked_mdp(P, r, B)
    _, V_star = T.value_iteration(PB, rB, GAMMA)
    V = T.policy_evaluation(PB, rB, T.extend_policy(T.greedy_masked_policy(Q[ids], m)), GAMMA)
    assert np.max(np.abs(V - V_star)) < 1e-9


# --------------------------------------------------------------------------- CLI

def test_cli_smoke(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(fourroom_cli, "SENSITIVITY_GAMMAS", (0.5, 0.9))
    rc = fourroom_cli.main(["--out", str(tmp_path), "--K", "300", "--seed", "1"])
    assert rc == 0
    res = json.loads((tmp_path / "results.json").read_text())
    for key in ("config", "mdp", "fig3", "fig7", "fig7c", "sensitivity_p0.999",
                "within_bounds", "all_within_bounds"):
        assert key in res
    assert res["all_within_bounds"] is True
    assert res["config"]["gamma"] == 0.9 and res["config"]["K"] == 300
    P = np.asarray(res["mdp"]["P_source"]["0.95"])
    assert P.shape == (4, 2, 4)
    np.testing.assert_allclose(P.sum(-1), 1.0)
    for p in ("0.95", "0.999"):
        f = res["fig7"][p]
        assert len(f["gap_V_K"]) == len(f["gap_policy"]) == 255
        assert max(f["gap_policy"]) <= f["bound_eq7"]
    assert len(res["fig7c"]["gap_policy"]) == 255
    assert len(res["fig7c"]["dataset"]["s"]) == 1000
    assert len(res["sensitivity_p0.999"]) == 6
    for name in ("fig3.png", "fig7.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    assert "Fig 7ab p_min=0.999" in capsys.readouterr().out
