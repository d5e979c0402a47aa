"""Exact tabular masked Bellman operator: the Four-room ground truth of paper section 3.

This module is the discrete twin of the continuous masked critic: the same masked
backup (paper Eq. 1-2 = appendix Eq. 5-6), computed exactly on a small MDP so that the
claims of section 3.1, Theorem 2 (appendix A.2) and appendix C.1 can be checked to
floating-point precision.  It is numpy only and does no I/O; every function is pure.

Conventions (0-based everywhere in code, 1-based in the paper's prose)
----------------------------------------------------------------------
* Rooms ``0..3`` are the paper's ``s_1..s_4`` laid out 2x2 and numbered clockwise::

        s_1 | s_2
        ----+----
        s_4 | s_3

  so every room touches exactly two others (``s_1-s_2``, ``s_2-s_3``, ``s_3-s_4``,
  ``s_4-s_1``) and the diagonal pairs (``s_1/s_3``, ``s_2/s_4``) do not touch.
* Skills: action ``0`` (the paper's ``a_1``) moves counter-clockwise, action ``1``
  (``a_2``) moves clockwise.  The eight state-action pairs are the eight doors taken in
  one direction, pair index ``i = 2*s + a``.  With this labelling "skill 2 unavailable at
  s_2" (section 3.1) is the door ``s_2 -> s_3`` of Figure 1(c).
* The target MDP ``M_B`` of section 3 has one more state, the absorbing sink
  ``s_bot`` with index ``S`` (=4 for the Four-room), reward 0.
* Arrays: transitions ``P[..., s, a, s']``, rewards ``r[..., s]``, action values
  ``Q[..., s, a]``, masks ``m[..., s, a]`` in {0, 1} (1 = available), blocking matrices
  ``B[..., s, s']`` in {0, 1} (0 = the transition s -> s' is blocked).  Functions accept
  leading batch dimensions wherever that is cheap, so one call can handle all 255 masks.
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple, Union

import numpy as np

N_ROOMS = 4
N_SKILLS = 2
ROOM_NAMES = ("s_1", "s_2", "s_3", "s_4")
SKILL_NAMES = ("a_1 (counter-clockwise)", "a_2 (clockwise)")
GOAL_ROOM = 2  # s_3: diagonally opposite s_1, so s_1 has two equally short routes to it
N_PAIRS = N_ROOMS * N_SKILLS
ALL_OPEN_MASK_ID = 2 ** N_PAIRS - 1  # every skill available: the unmodified source MDP

#: Absolute tolerance of the greedy policy's tie test (see :func:`greedy_masked_policy`).
TIE_TOL = 1e-9
#: Tolerance used to decide argmax membership of a successor (A.1's ``s_d``).
ARGMAX_TOL = 1e-12


# ---------------------------------------------------------------------------------------
# The source MDP (paper section 3, Figure 1(b))
# ---------------------------------------------------------------------------------------

def intended_successors() -> np.ndarray:
    """``s_d(s, a)`` of Theorem 2 for the Four-room: int array (4, 2).

    Action 0 goes counter-clockwise (``s -> s-1 mod 4``), action 1 clockwise
    (``s -> s+1 mod 4``).
    """
    s = np.arange(N_ROOMS)
    return np.stack([(s - 1) % N_ROOMS, (s + 1) % N_ROOMS], axis=1)


def slip_weights(kind: str = "uniform") -> np.ndarray:
    """Where a skill goes when it misses its intended room: weights (4, 2, 4), rows sum to 1.

    ``"uniform"``     the missing mass is spread evenly over the three other rooms
                      (the current room, the other neighbour and the diagonal room);
    ``"stay"``        the skill fails in place: the agent stays in its room;
    ``"other_door"``  the agent leaves through the other door of the room.
    """
    succ = intended_successors()
    w = np.zeros((N_ROOMS, N_SKILLS, N_ROOMS))
    for s in range(N_ROOMS):
        for a in range(N_SKILLS):
            d = succ[s, a]
            if kind == "uniform":
                w[s, a, :] = 1.0
                w[s, a, d] = 0.0
            elif kind == "stay":
                w[s, a, s] = 1.0
            elif kind == "other_door":
                w[s, a, succ[s, 1 - a]] = 1.0
            else:
                raise ValueError(f"unknown slip model {kind!r}")
    return w / w.sum(-1, keepdims=True)


def fourroom_mdp(p_min: Union[float, np.ndarray], slip: Union[str, np.ndarray] = "uniform",
                 goal: int = GOAL_ROOM) -> Tuple[np.ndarray, np.ndarray]:
    """The Four-room skill abstraction (Figure 1(b)): returns ``(P, r)``.

    ``P[s, a, s'] = q(s,a)`` for the intended room ``s' = s_d(s, a)`` and
    ``(1 - q(s,a)) * w[s, a, s']`` elsewhere, where ``q`` is ``p_min`` (a scalar, or an
    array (4, 2) of per-pair success probabilities) and ``w`` the slip distribution (a
    name understood by :func:`slip_weights`, or weights (4, 2, 4) that are zero on the
    intended room).  ``r(s) = 1`` in the goal room, 0 elsewhere (state rewards, A.1).
    Choose ``q`` large enough that the intended room stays the most likely successor,
    otherwise ``p_min`` of Theorem 2 is not ``min q``.
    """
    succ = intended_successors()
    w = slip_weights(slip) if isinstance(slip, str) else np.asarray(slip, dtype=float)
    onehot = np.zeros((N_ROOMS, N_SKILLS, N_ROOMS))
    onehot[np.arange(N_ROOMS)[:, None], np.arange(N_SKILLS)[None, :], succ] = 1.0
    if np.any(w * onehot):
        raise ValueError("slip weights must be zero on the intended successor")
    w = w / w.sum(-1, keepdims=True)
    q = np.broadcast_to(np.asarray(p_min, dtype=float), (N_ROOMS, N_SKILLS))[..., None]
    P = q * onehot + (1.0 - q) * w
    r = np.zeros(N_ROOMS)
    r[goal] = 1.0
    return P, r


def p_min_of(P: np.ndarray) -> float:
    """Theorem 2's ``p_min = min_{s,a} max_{s'} p(s'|s,a)``."""
    return float(np.min(np.max(P, axis=-1)))


# ---------------------------------------------------------------------------------------
# Blocking, target MDP and masks (section 3 and appendix A.1)
# ---------------------------------------------------------------------------------------

def blocked_mdp(P: np.ndarray, r: np.ndarray, B: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """The target MDP ``M_B`` of section 3 / A.1 with the absorbing sink appended.

    ``p_B(s_j | s_i, a) = 0`` when ``B[i, j] = 0``; the removed mass goes to the sink:
    ``p_B(s_bot | s_i, a) = sum_j (1 - B[i, j]) p(s_j | s_i, a)``; the sink loops on
    itself under every action with reward 0; all other transitions are unchanged.
    Inputs ``P (..., S, A, S)``, ``r (S,)``, ``B (..., S, S)``; returns
    ``P_B (..., S+1, A, S+1)`` and ``r_B (S+1,)``.
    """
    P = np.asarray(P, dtype=float)
    B = np.asarray(B)
    batch = np.broadcast_shapes(P.shape[:-3], B.shape[:-2])
    S, A = P.shape[-3], P.shape[-2]
    P = np.broadcast_to(P, batch + P.shape[-3:])
    keep = np.broadcast_to(B, batch + B.shape[-2:])[..., :, None, :].astype(float)
    PB = np.zeros(batch + (S + 1, A, S + 1))
    PB[..., :S, :, :S] = P * keep
    PB[..., :S, :, S] = (P * (1.0 - keep)).sum(-1)
    PB[..., S, :, S] = 1.0
    rB = np.append(np.asarray(r, dtype=float), 0.0)
    return PB, rB


def mask_from_blocking(P: np.ndarray, B: np.ndarray, atol: float = ARGMAX_TOL) -> np.ndarray:
    """The availability mask of appendix A.1 (the ``m`` of Eq. 5).

    ``m(s_i, a) = 0`` iff some most likely successor ``s_j in argmax_s p(s|s_i, a)`` has
    ``B[i, j] = 0``; ``m = 1`` otherwise.  Argmax membership uses ``atol`` so that exact
    ties (e.g. ``p_min = 0.5`` with the "other_door" slip) count every tied room.
    Returns int array ``(..., S, A)``.
    """
    P = np.asarray(P, dtype=float)
    top = P >= P.max(-1, keepdims=True) - atol                     # (..., S, A, S)
    blocked = np.asarray(B)[..., :, None, :] == 0                  # (..., S, 1, S)
    return (~np.any(top & blocked, axis=-1)).astype(int)


def blocking_from_mask(m: np.ndarray, succ: Optional[np.ndarray] = None) -> np.ndarray:
    """The blocking matrix that a Four-room mask stands for (appendix C.1's 255 targets).

    ``B[s, s_d(s, a)] = 0`` iff ``m(s, a) = 0``; every other entry is 1 (slip transitions
    are never blocked on their own).  In the Four-room the eight pairs have eight distinct
    intended transitions, so this map is one to one and
    ``mask_from_blocking(P, blocking_from_mask(m)) == m`` whenever the intended room is the
    unique most likely successor.  Input ``m (..., S, A)``; returns ``B (..., S, S)``.
    """
    m = np.asarray(m)
    succ = intended_successors() if succ is None else np.asarray(succ)
    S, A = succ.shape
    B = np.ones(m.shape[:-2] + (S, S), dtype=int)
    for s in range(S):
        for a in range(A):
            B[..., s, succ[s, a]] = np.where(m[..., s, a] == 0, 0, B[..., s, succ[s, a]])
    return B


def mask_from_id(mask_id: Union[int, np.ndarray], S: int = N_ROOMS, A: int = N_SKILLS) -> np.ndarray:
    """Mask number -> mask ``(..., S, A)``: bit ``i = A*s + a`` of the number is ``m(s, a)``."""
    ids = np.asarray(mask_id)
    bits = (ids[..., None] >> np.arange(S * A)) & 1
    return bits.reshape(ids.shape + (S, A)).astype(int)


def mask_to_id(m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`mask_from_id`."""
    m = np.asarray(m)
    flat = m.reshape(m.shape[:-2] + (-1,)).astype(np.int64)
    return (flat << np.arange(flat.shape[-1])).sum(-1)


def nontrivial_mask_ids() -> np.ndarray:
    """The 2^8 - 1 = 255 target MDPs of appendix C.1: every mask except the all-available
    one (which is the unmodified source MDP).  The all-blocked mask (id 0) is included."""
    return np.arange(ALL_OPEN_MASK_ID)


# ---------------------------------------------------------------------------------------
# The masked Bellman operator (Eq. 5-6) and its iterates
# ---------------------------------------------------------------------------------------

def masked_value(Q: np.ndarray, m: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``V^m Q`` of Eq. (6) (= Eq. 2): max over available actions, ``r(s)`` if none.

    ``Q (..., S, A)``, ``m (..., S, A)``, ``r (..., S)`` broadcast together; returns
    ``(..., S)``.  On the source states only: the sink value is 0 (A.2's extension
    ``(T^m f)(s_bot, .) := 0``), see :func:`extend_to_sink`.
    """
    avail = np.asarray(m) != 0
    Q, avail = np.broadcast_arrays(np.asarray(Q, dtype=float), avail)
    best = np.where(avail, Q, -np.inf).max(-1)
    return np.where(avail.any(-1), best, np.broadcast_to(r, best.shape))


def masked_bellman(Q: np.ndarray, P: np.ndarray, r: np.ndarray, m: np.ndarray,
                   gamma: float) -> np.ndarray:
    """``T^m Q`` of Eq. (5) (= Eq. 1), computed in the *source* MDP ``P``.

    ``(T^m Q)(s, a) = r(s) + gamma * m(s, a) * <p(s, a), V^m Q>``: a masked pair only
    keeps its immediate reward, an available pair backs up the masked value of the
    source successors (the operator never sees ``B`` or the sink).
    """
    V = masked_value(Q, m, r)                                     # (..., S)
    PV = (np.asarray(P) @ V[..., None, :, None])[..., 0]           # (..., S, A)
    return np.asarray(r, dtype=float)[..., :, None] + gamma * np.asarray(m) * PV


def iterate_masked_bellman(Q0: np.ndarray, P: np.ndarray, r: np.ndarray, m: np.ndarray,
                           gamma: float, K: int) -> np.ndarray:
    """``Q^K = (T^m)^K Q^0`` (Theorem 2's iteration ``Q^{k+1} = T^m Q^k``)."""
    Q = np.asarray(Q0, dtype=float)
    for _ in range(int(K)):
        Q = masked_bellman(Q, P, r, m, gamma)
    return Q


def extend_to_sink(x: np.ndarray, axis_is_state: int = -2) -> np.ndarray:
    """Append the sink with value 0 (A.2: ``(T^m f)(s_bot, .) := 0`` and hence
    ``(V^m f)(s_bot) = 0``).  Use ``axis_is_state=-2`` for Q arrays (..., S, A) and
    ``-1`` for value arrays (..., S)."""
    x = np.asarray(x, dtype=float)
    pad = [(0, 0)] * x.ndim
    pad[axis_is_state] = (0, 1)
    return np.pad(x, pad)


# ---------------------------------------------------------------------------------------
# Exact planning in M_B: optimal values and policy evaluation
# ---------------------------------------------------------------------------------------

def bellman_optimal(Q: np.ndarray, P: np.ndarray, r: np.ndarray, gamma: float) -> np.ndarray:
    """The standard Bellman optimality operator ``(T Q)(s,a) = r(s) + gamma <p(s,a), V Q>``
    (A.1).  Equals :func:`masked_bellman` with the all-ones mask."""
    V = np.asarray(Q).max(-1)
    return np.asarray(r, dtype=float)[..., :, None] + gamma * (np.asarray(P) @ V[..., None, :, None])[..., 0]


def policy_evaluation(P: np.ndarray, r: np.ndarray, pi: np.ndarray, gamma: float) -> np.ndarray:
    """Exact ``V^pi`` by the linear solve ``(I - gamma P_pi) V = r``.

    ``pi (..., S, A)`` are action probabilities (a deterministic policy is one-hot), so
    the "random otherwise" branch of Theorem 2 is evaluated exactly, with no sampling.
    """
    P = np.asarray(P, dtype=float)
    P_pi = np.einsum("...sa,...sat->...st", pi, P)
    S = P.shape[-1]
    rhs = np.broadcast_to(np.asarray(r, dtype=float), P_pi.shape[:-1])
    return np.linalg.solve(np.eye(S) - gamma * P_pi, rhs[..., None])[..., 0]


def greedy_policy(Q: np.ndarray, tie_tol: float = TIE_TOL) -> np.ndarray:
    """Unmasked greedy policy, lowest action index among ties (one-hot ``(..., S, A)``)."""
    return greedy_masked_policy(Q, np.ones(np.shape(Q), dtype=int), tie_tol)


def value_iteration(P: np.ndarray, r: np.ndarray, gamma: float, tol: float = 1e-13,
                    max_iter: int = 100_000) -> Tuple[np.ndarray, np.ndarray]:
    """``Q*`` and ``V*`` of an MDP (here the extended ``M_B``), exact to rounding.

    Value iteration ``Q <- T Q`` from ``Q = 0`` until the sup-norm change is below
    ``tol`` (so ``|Q - Q*| <= tol * gamma / (1 - gamma)``), then a policy-iteration polish:
    the greedy policy is evaluated by a linear solve and improved until it is stable, so
    the returned values are those of an optimal policy computed without truncation error.
    Batched over leading dimensions of ``P``.
    """
    P = np.asarray(P, dtype=float)
    Q = np.zeros(P.shape[:-1])
    for _ in range(max_iter):
        Qn = bellman_optimal(Q, P, r, gamma)
        done = np.max(np.abs(Qn - Q)) < tol
        Q = Qn
        if done:
            break
    else:  # pragma: no cover - gamma < 1 always converges
        raise RuntimeError("value iteration did not converge")
    pi = greedy_policy(Q)
    for _ in range(100):
        V = policy_evaluation(P, r, pi, gamma)
        Q = np.asarray(r, dtype=float)[..., :, None] + gamma * (P @ V[..., None, :, None])[..., 0]
        new_pi = greedy_policy(Q)
        # Switch only where the new action is better by more than the tie tolerance.
        gain = (Q * new_pi).sum(-1) - (Q * pi).sum(-1)
        switch = gain > TIE_TOL
        if not np.any(switch):
            break
        pi = np.where(switch[..., None], new_pi, pi)
    return Q, Q.max(-1)


# ---------------------------------------------------------------------------------------
# The masked greedy policy (Theorem 2)
# ---------------------------------------------------------------------------------------

def greedy_masked_policy(Q: np.ndarray, m: np.ndarray, tie_tol: float = TIE_TOL) -> np.ndarray:
    """``pi_m(s) = argmax_{a: m(s,a)=1} Q(s, a)`` of Theorem 2 as action probabilities.

    Ties (available actions within ``tie_tol`` of the best) go to the lowest action index,
    deterministically.  In a state with no available action Theorem 2 says "randomly": we
    use the uniform distribution over all actions, evaluated exactly by
    :func:`policy_evaluation`.  Returns ``(..., S, A)``.
    """
    Q = np.asarray(Q, dtype=float)
    avail = np.broadcast_to(np.asarray(m) != 0, Q.shape)
    best = np.where(avail, Q, -np.inf).max(-1, keepdims=True)
    cand = avail & (Q >= best - tie_tol)
    A = Q.shape[-1]
    pi = np.zeros(Q.shape)
    first = np.argmax(cand, axis=-1)
    np.put_along_axis(pi, first[..., None], 1.0, axis=-1)
    none = ~avail.any(-1)
    return np.where(none[..., None], 1.0 / A, pi)


def tied_policy_gaps(Q: np.ndarray, m: np.ndarray, PB: np.ndarray, rB: np.ndarray,
                     V_star: np.ndarray, gamma: float,
                     tie_tol: float = TIE_TOL) -> Tuple[float, float, int]:
    """How much the tie-breaking rule matters, for one (unbatched) case.

    Enumerates every deterministic masked greedy policy consistent with ``Q`` (any choice
    among the available actions within ``tie_tol`` of the best; uniform where none is
    available), evaluates each exactly in ``M_B`` and returns
    ``(min gap, max gap, number of such policies)`` of ``||V^pi - V*||_inf``.  A uniformly
    random tie-breaker draws one of these policies, so its gap lies in this range.
    """
    Q = np.asarray(Q, dtype=float)
    avail = np.asarray(m) != 0
    S, A = Q.shape
    choices = []
    for s in range(S):
        if not avail[s].any():
            choices.append([None])
            continue
        best = Q[s][avail[s]].max()
        choices.append([a for a in range(A) if avail[s, a] and Q[s, a] >= best - tie_tol])
    grids = np.array(np.meshgrid(*[np.arange(len(c)) for c in choices], indexing="ij"))
    combos = grids.reshape(S, -1).T
    pis = np.zeros((len(combos), S, A))
    for k, combo in enumerate(combos):
        for s, j in enumerate(combo):
            a = choices[s][j]
            if a is None:
                pis[k, s, :] = 1.0 / A
            else:
                pis[k, s, a] = 1.0
    V = policy_evaluation(PB, rB, extend_policy(pis), gamma)
    gaps = np.max(np.abs(V - V_star), axis=-1)
    return float(gaps.min()), float(gaps.max()), len(combos)


def extend_policy(pi: np.ndarray) -> np.ndarray:
    """Add the sink row (uniform; every action loops there) to a source-state policy."""
    pi = np.asarray(pi, dtype=float)
    sink = np.full(pi.shape[:-2] + (1, pi.shape[-1]), 1.0 / pi.shape[-1])
    return np.concatenate([pi, sink], axis=-2)


# ---------------------------------------------------------------------------------------
# Theorem 2 and its pieces
# ---------------------------------------------------------------------------------------

def theorem2_bound(gamma: float, K: int, p_min: float) -> float:
    """Eq. (7): ``||V^{pi_m^K}_{M_B} - V*_{M_B}||_inf <= 2 g^K/(1-g)^2
    + [2 g (1+g)(1-g^K) + g (1-g)^2] / (1-g)^3 * (1 - p_min)``."""
    g, e = float(gamma), 1.0 - float(p_min)
    return (2 * g ** K / (1 - g) ** 2
            + (2 * g * (1 + g) * (1 - g ** K) + g * (1 - g) ** 2) / (1 - g) ** 3 * e)


def q_error_bound(gamma: float, K: int, p_min: float) -> float:
    """``||Q^K - Q*_{M_B}||_inf`` bound from the proof of Theorem 2: Eq. (43) with the
    initial error ``1/(1-g)`` and ``||T^m Q* - Q*|| <= g(1+g)/(1-g) (1-p_min)`` (Eq. 54)."""
    g, e = float(gamma), 1.0 - float(p_min)
    return g ** K / (1 - g) + (1 - g ** K) / (1 - g) * g * (1 + g) / (1 - g) * e


def lemma1_bound(gamma: float, p_min: float) -> float:
    """Lemma 1: ``||V^m Q* - V Q*||_inf <= g/(1-g) (1 - p_min)``."""
    return float(gamma) / (1 - float(gamma)) * (1.0 - float(p_min))


def value_estimate_bound(gamma: float, K: int, p_min: float) -> float:
    """Bound on the Figure 7(a) quantity ``||V^m Q^K - V*_{M_B}||_inf``.

    Not stated in the paper; it follows from its pieces: ``V^m`` is 1-Lipschitz in
    sup-norm (Eq. 23-26), so ``||V^m Q^K - V Q*|| <= ||Q^K - Q*|| + ||V^m Q* - V Q*||``,
    i.e. :func:`q_error_bound` + :func:`lemma1_bound`.  It never exceeds Eq. (7).
    """
    return q_error_bound(gamma, K, p_min) + lemma1_bound(gamma, p_min)


def lemma3_bound(f_error: float, gamma: float, p_min: float) -> float:
    """Lemma 3: ``||V^{pi_{f,m}} - V*|| <= (2 ||f - Q*||_inf + g (1 - p_min)) / (1 - g)``
    for any ``f`` (its greedy masked policy, ties and the no-action case as in
    :func:`greedy_masked_policy`)."""
    g = float(gamma)
    return (2.0 * float(f_error) + g * (1.0 - float(p_min))) / (1 - g)


def linf(x: np.ndarray, axes: Tuple[int, ...]) -> np.ndarray:
    """Sup-norm over the given axes."""
    return np.max(np.abs(x), axis=axes)


def evaluate_masked(P: np.ndarray, r: np.ndarray, B: np.ndarray, gamma: float, K: int,
                    Q0: np.ndarray, m: Optional[np.ndarray] = None,
                    tie_tol: float = TIE_TOL) -> Dict[str, np.ndarray]:
    """Everything Theorem 2 talks about for one source MDP and blocking (batched).

    ``m`` defaults to :func:`mask_from_blocking`.  Returns a dict of arrays with the
    leading batch shape: ``mask``, ``Q_K``, ``V_K`` (``V^m Q^K`` with the sink, 0 there),
    ``policy`` (``pi_m^K`` on source states), ``V_pi`` (its exact value in ``M_B``),
    ``Q_star``/``V_star`` (of ``M_B``), the gaps ``gap_V_K``, ``gap_policy``, ``gap_Q``
    (sup over all S+1 states), and the bounds ``bound_eq7``, ``bound_V_K``, ``bound_Q``.
    """
    P = np.asarray(P, dtype=float)
    if m is None:
        m = mask_from_blocking(P, B)
    PB, rB = blocked_mdp(P, r, B)
    Q_star, V_star = value_iteration(PB, rB, gamma)
    Q_K = iterate_masked_bellman(Q0, P, r, m, gamma, K)
    Q_K = np.broadcast_to(Q_K, np.broadcast_shapes(Q_K.shape, np.shape(m)))
    V_K = extend_to_sink(masked_value(Q_K, m, r), axis_is_state=-1)
    pi = greedy_masked_policy(Q_K, m, tie_tol)
    V_pi = policy_evaluation(PB, rB, extend_policy(pi), gamma)
    Q_K_ext = extend_to_sink(Q_K) if K > 0 else extend_to_sink(np.broadcast_to(Q0, Q_K.shape))
    pmin = np.min(np.max(P, axis=-1), axis=(-2, -1))
    batch = V_star.shape[:-1]
    pmin = np.broadcast_to(pmin, batch)
    return {
        "mask": np.broadcast_to(m, batch + np.shape(m)[-2:]),
        "Q_K": Q_K, "V_K": V_K, "policy": pi, "V_pi": V_pi,
        "Q_star": Q_star, "V_star": V_star,
        "gap_V_K": linf(V_K - V_star, (-1,)),
        "gap_policy": linf(V_pi - V_star, (-1,)),
        "gap_Q": linf(Q_K_ext - Q_star, (-2, -1)),
        "p_min": pmin,
        "bound_eq7": np.vectorize(theorem2_bound)(gamma, K, pmin),
        "bound_V_K": np.vectorize(value_estimate_bound)(gamma, K, pmin),
        "bound_Q": np.vectorize(q_error_bound)(gamma, K, pmin),
    }


# ---------------------------------------------------------------------------------------
# Figure 7(c): a mask-conditioned critic learned from random-policy data
# ---------------------------------------------------------------------------------------

def random_policy_dataset(P: np.ndarray, r: np.ndarray, n: int,
                          rng: np.random.Generator) -> Dict[str, np.ndarray]:
    """``n`` interactions of the uniform random policy in the source MDP, one trajectory
    from a uniformly drawn start room (no resets): arrays ``s, a, r, s_next`` of length n."""
    S, A, _ = P.shape
    s = np.empty(n, dtype=int)
    a = rng.integers(A, size=n)
    s_next = np.empty(n, dtype=int)
    cur = int(rng.integers(S))
    cdf = np.cumsum(P, axis=-1)
    u = rng.random(n)
    for t in range(n):
        s[t] = cur
        nxt = int(np.searchsorted(cdf[cur, a[t]], u[t], side="right"))
        cur = min(nxt, S - 1)
        s_next[t] = cur
    return {"s": s, "a": a, "r": np.asarray(r, dtype=float)[s], "s_next": s_next}


def fit_mask_conditioned_q(data: Dict[str, np.ndarray], S: int, A: int, gamma: float,
                           rounds: int, masks_per_round: int, rng: np.random.Generator,
                           Q0: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
    """Offline mask-conditioned critic ``Q(m, s, a)`` from a fixed dataset (Figure 7(c)).

    A table over all ``2^(S*A)`` masks (the mask is part of the critic's input, as in
    MSTT).  Each round draws ``masks_per_round`` masks uniformly with replacement and, for
    each, applies one masked Bellman update on the whole dataset: the sample target
    ``r_i + gamma m(s_i, a_i) (V^m Q_m)(s'_i)`` (Eq. 5 with the observed successor in place
    of the expectation) averaged over the transitions with the same ``(s, a)``.  Pairs
    without data keep their current value.  No model of ``p``, no ``B`` and no target
    data are used.  ``r(s)`` for the no-action branch of Eq. 6 is read off the data
    (0 for a room never visited).  Returns ``(Q, updates)`` with ``Q (2^(S*A), S, A)`` and the number of
    updates each mask received.
    """
    n_masks = 2 ** (S * A)
    masks = mask_from_id(np.arange(n_masks), S, A)                # (M, S, A)
    if Q0 is None:
        Q0 = np.zeros((S, A))
    Q = np.broadcast_to(np.asarray(Q0, dtype=float), (n_masks, S, A)).copy()
    pair = data["s"] * A + data["a"]
    onehot = np.zeros((len(pair), S * A))
    onehot[np.arange(len(pair)), pair] = 1.0
    counts = onehot.sum(0)
    seen = counts > 0
    r_states = np.zeros(S)
    r_states[data["s"]] = data["r"]          # r is a function of the state (A.1)
    updates = np.zeros(n_masks, dtype=int)
    for _ in range(int(rounds)):
        ids = rng.choice(n_masks, size=masks_per_round, replace=False)
        Qb, mb = Q[ids], masks[ids]                                # (b, S, A)
        V = masked_value(Qb, mb, r_states)                         # (b, S)
        m_i = mb.reshape(len(ids), -1)[:, pair]                    # (b, n)
        target = data["r"][None, :] + gamma * m_i * V[:, data["s_next"]]
        mean = (target @ onehot) / np.maximum(counts, 1.0)         # (b, S*A)
        new = np.where(seen[None, :], mean, Qb.reshape(len(ids), -1))
        Q[ids] = new.reshape(len(ids), S, A)
        updates[ids] += 1
    return Q, updates
