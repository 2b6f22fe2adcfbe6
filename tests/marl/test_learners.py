"""Tabular learners: Welch's test, independent Q-learning, the solo loop, CQ-learning."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

from mbds_formal.envs.gridworld_abstraction import DOWN, LEFT, RIGHT, STAY, UP, GridworldAbstraction
from mbds_formal.envs.gridworld_maps import GridMap, load_map, parse_map
from mbds_formal.errors import ExperimentError
from mbds_formal.marl.cq import CQConfig, CQLearner
from mbds_formal.marl.learners import (
    IndependentQ,
    Learner,
    QConfig,
    SoloLearner,
    Transition,
    greedy_rollout,
    student_t_sf,
    train_solo,
    welch_t_test,
)

CORRIDOR = parse_map("name corridor\ngrid\n.......\n")  # cells 0..6, one row


def bfs_steps(grid: GridMap, start: tuple[int, int], goal: tuple[int, int]) -> int:
    """Shortest number of moves on the map, from the map itself (not from the abstraction)."""
    dist = {start: 0}
    todo = deque([start])
    while todo:
        r, c = todo.popleft()
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            nxt = (r + dr, c + dc)
            if grid.is_free(nxt) and nxt not in dist:
                dist[nxt] = dist[(r, c)] + 1
                todo.append(nxt)
    return dist[goal]


# ---------------------------------------------------------------- Student t / Welch
@pytest.mark.parametrize("t", [0.0, 0.3, 1.0, 2.5, 10.0, -4.0])
def test_student_t_tail_closed_forms(t):
    # df = 1 is Cauchy, df = 2 has a closed form too
    assert student_t_sf(t, 1.0) == pytest.approx(1 - 2 / math.pi * math.atan(abs(t)), abs=1e-12)
    assert student_t_sf(t, 2.0) == pytest.approx(1 - abs(t) / math.sqrt(2 + t * t), abs=1e-12)


@pytest.mark.parametrize(
    "df,t975", [(5, 2.570582), (10, 2.228139), (30, 2.042272), (1e9, 1.959964)]
)
def test_student_t_tail_table_critical_values(df, t975):
    assert student_t_sf(t975, df) == pytest.approx(0.05, abs=2e-7)


@pytest.mark.parametrize("df,t", [(3.7, 1.3), (5.52, 2.25), (0.8, 0.5), (17.3, 3.0)])
def test_student_t_tail_against_numerical_integration(df, t):
    log_c = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)
    # P(|T| >= t) = 1 - 2 * integral_0^t pdf
    x = np.linspace(0.0, t, 200_001)
    pdf = np.exp(log_c - (df + 1) / 2 * np.log1p(x * x / df))
    inner = float(np.sum((pdf[1:] + pdf[:-1]) / 2 * np.diff(x)))
    assert student_t_sf(t, df) == pytest.approx(1 - 2 * inner, abs=1e-8)


def test_student_t_tail_rejects_bad_df():
    with pytest.raises(ExperimentError):
        student_t_sf(1.0, 0.0)
    with pytest.raises(ExperimentError):
        student_t_sf(1.0, math.nan)


def test_welch_hand_computed():
    a, b = [1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 6.0, 8.0, 10.0]
    # means 2.5 and 6, variances 5/3 and 10: se^2 = 5/12 + 2 = 29/12
    res = welch_t_test(a, b)
    assert res.t == pytest.approx(-3.5 / math.sqrt(29 / 12), rel=1e-12)
    assert res.df == pytest.approx((29 / 12) ** 2 / ((5 / 12) ** 2 / 3 + 2**2 / 4), rel=1e-12)
    assert res.t == pytest.approx(-2.2514363, abs=1e-7)
    assert res.df == pytest.approx(5.5207877, abs=1e-7)
    assert 0.05 < res.p < 0.1  # between the df=5 and df=6 two-sided 5% critical values
    assert welch_t_test(b, a).p == pytest.approx(res.p)
    assert welch_t_test(b, a).t == pytest.approx(-res.t)


def test_welch_equal_samples_not_different():
    res = welch_t_test([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert res.t == 0.0 and res.p == pytest.approx(1.0)


def test_welch_zero_variance_cases():
    same = welch_t_test([-1.0] * 20, [-1.0] * 7)
    assert (same.t, same.p) == (0.0, 1.0) and math.isnan(same.df)
    diff = welch_t_test([-11.0] * 20, [-1.0] * 20)
    assert diff.t == -math.inf and diff.p == 0.0
    # single observations count as constants (a deterministic solo baseline)
    assert welch_t_test([-1.0], [-1.0]).p == 1.0
    assert welch_t_test([100.0], [-1.0]).p == 0.0
    # float noise in a constant sample is not variance
    assert welch_t_test([0.1 + 0.2] * 10, [0.3] * 10).p == 1.0
    # one constant sample: a one-sample t-test of the other against the constant, df = n - 1
    x = [-1.0] * 16 + [-11.0] * 4
    res = welch_t_test(x, [-1.0] * 20)
    m, sd = np.mean(x), np.std(x, ddof=1)
    assert res.df == pytest.approx(19.0)
    assert res.t == pytest.approx((m + 1) / (sd / math.sqrt(20)))
    assert res.p == pytest.approx(student_t_sf(res.t, 19.0))
    with pytest.raises(ExperimentError):
        welch_t_test([], [1.0])


# ---------------------------------------------------------------- IQL and the solo loop
def test_learners_implement_the_protocols():
    rng = np.random.default_rng(0)
    for learner in (IndependentQ(2, 7, rng=rng), CQLearner(2, 7, rng=rng)):
        assert isinstance(learner, Learner)
        assert isinstance(learner, SoloLearner)


def test_iql_learns_corridor_shortest_path():
    ab = GridworldAbstraction(CORRIDOR, 1)
    learner = IndependentQ(1, ab.n_cells, rng=np.random.default_rng(3))
    train_solo(learner, 0, ab.move, 0, 6, 200, 100, np.random.default_rng(0))
    assert greedy_rollout(learner, 0, ab.move, 0, 6, 50) == [0, 1, 2, 3, 4, 5, 6]
    assert learner.act(0, (2,), explore=False) == RIGHT


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_iql_learns_isr_agent0_shortest_path(seed):
    grid = load_map("ISR")
    ab = GridworldAbstraction(grid, 4)
    start, goal = ab.cell_index(grid.starts[0]), ab.cell_index(grid.goals[0])
    learner = IndependentQ(4, ab.n_cells, QConfig(), rng=np.random.default_rng(seed))
    lengths = train_solo(learner, 0, ab.move, start, goal, 300, 200, np.random.default_rng(seed))
    path = greedy_rollout(learner, 0, ab.move, start, goal, 200)
    assert path[-1] == goal
    assert len(path) - 1 == bfs_steps(grid, grid.starts[0], grid.goals[0])
    assert len(lengths) == 300 and lengths[-1] <= 200
    assert np.all(learner.q[1:] == 0)  # the other agents were not touched
    assert learner.epsilon[1:] == [1.0] * 3 and learner.epsilon[0] < 1.0


def test_train_solo_rewards_and_truncation():
    class Recorder:
        def __init__(self) -> None:
            self.seen: list[tuple[int, int, int, float, int, bool]] = []
            self.ended = 0

        def solo_act(self, i: int, cell: int, *, explore: bool = True) -> int:
            return RIGHT

        def solo_observe(self, i, cell, action, reward, next_cell, done) -> None:
            self.seen.append((i, cell, action, reward, next_cell, done))

        def solo_end_episode(self, i: int) -> None:
            self.ended += 1

    ab = GridworldAbstraction(CORRIDOR, 1)
    rec = Recorder()
    assert train_solo(rec, 0, ab.move, 3, 6, 2, 10, np.random.default_rng(0)) == [3, 3]
    assert rec.seen[:3] == [
        (0, 3, 4, -1.0, 4, False),
        (0, 4, 4, -1.0, 5, False),
        (0, 5, 4, 100.0, 6, True),
    ]
    assert rec.ended == 2
    rec = Recorder()
    assert train_solo(rec, 0, ab.move, [0, 1], 6, 5, 2, np.random.default_rng(0)) == [2] * 5
    assert not any(s[5] for s in rec.seen)  # truncated, never done
    assert {s[1] for s in rec.seen if s[1] in (0, 1)}  # starts drawn from the sequence
    with pytest.raises(ExperimentError, match="no start cells"):
        train_solo(rec, 0, ab.move, [], 6, 1, 2, np.random.default_rng(0))
    with pytest.raises(ExperimentError, match="max_steps >= 1"):
        train_solo(rec, 0, ab.move, 0, 6, 1, 0, np.random.default_rng(0))


def test_iql_penalty_extra_update():
    learner = IndependentQ(2, 7, QConfig(alpha=0.5), rng=np.random.default_rng(0))
    learner.q[1, 4] = [0.0, 0.0, 0.0, 0.0, 2.0]
    learner.observe(1, Transition((0, 3), STAY, -1.0, (0, 4), False, proposed=RIGHT, penalty=-10.0))
    g = learner.config.gamma
    assert learner.q[1, 3, STAY] == pytest.approx(0.5 * (-1.0 + g * 2.0))
    assert learner.q[1, 3, RIGHT] == pytest.approx(0.5 * (-10.0 + g * 2.0))
    for _ in range(60):  # with a worthless next state, Q(s, proposed) tends to the penalty
        learner.observe(
            1, Transition((0, 5), STAY, -1.0, (0, 6), False, proposed=UP, penalty=-10.0)
        )
    assert learner.q[1, 5, UP] == pytest.approx(-10.0, abs=1e-6)
    before = learner.q.copy()
    learner.observe(
        0, Transition((2, 0), RIGHT, -1.0, (3, 0), False, proposed=RIGHT, penalty=-10.0)
    )
    changed = np.argwhere(learner.q != before)
    assert changed.tolist() == [[0, 2, RIGHT]]  # proposed == executed: no extra update


def test_iql_determinism():
    def run(seed: int) -> np.ndarray:
        grid = load_map("ISR")
        ab = GridworldAbstraction(grid, 4)
        learner = IndependentQ(4, ab.n_cells, rng=np.random.default_rng(seed))
        for i in range(4):
            s, g = ab.cell_index(grid.starts[i]), ab.cell_index(grid.goals[i])
            train_solo(learner, i, ab.move, s, g, 50, 100, np.random.default_rng(seed))
        return learner.q

    assert np.array_equal(run(7), run(7))
    assert not np.array_equal(run(7), run(8))


@pytest.mark.parametrize(
    "make, needle",
    [
        (lambda: QConfig(alpha=0.0), "alpha must be in (0, 1], not 0.0"),
        (lambda: QConfig(gamma=1.5), "gamma must be in [0, 1], not 1.5"),
        (lambda: QConfig(epsilon=0.01, epsilon_min=0.1), "epsilon_min <= epsilon"),
        (lambda: QConfig(epsilon_decay=0.0), "epsilon_decay must be in (0, 1]"),
        (lambda: CQConfig(alpha=2.0), "alpha must be in (0, 1], not 2.0"),
        (lambda: CQConfig(window=1), "at least 2 samples, not 1"),
        (lambda: CQConfig(significance=1.0), "significance must be in (0, 1), not 1.0"),
        (lambda: CQConfig(margin=-1.0), "margin must be >= 0"),
        (lambda: CQConfig(joint_epsilon_decay=0.0), "joint_epsilon_decay must be in (0, 1]"),
        (lambda: CQConfig(joint_epsilon=0.5, joint_epsilon_min=0.6), "joint_epsilon_min"),
        (lambda: IndependentQ(0, 7, rng=np.random.default_rng(0)), "0 agents"),
        (lambda: CQLearner(2, 0, rng=np.random.default_rng(0)), "0 cells"),
    ],
)
def test_configs_raise_typed_errors(make, needle):
    with pytest.raises(ExperimentError) as info:
        make()
    assert needle in str(info.value)
    assert not isinstance(info.value, ValueError)  # a typed error, not a ValueError


def test_learners_use_the_envs_action_count():
    from mbds_formal.envs import gridworld_v0

    learner = CQLearner(1, 3, rng=np.random.default_rng(0))
    assert learner.q.shape == (1, 3, gridworld_v0.N_ACTIONS)
    assert IndependentQ(1, 3, rng=np.random.default_rng(0)).n_actions == gridworld_v0.N_ACTIONS


# ---------------------------------------------------------------- CQ-learning
def test_cq_solo_phase_learns_isr_shortest_paths():
    grid = load_map("ISR")
    ab = GridworldAbstraction(grid, 4)
    learner = CQLearner(4, ab.n_cells, rng=np.random.default_rng(0))
    for i in range(4):
        s, g = ab.cell_index(grid.starts[i]), ab.cell_index(grid.goals[i])
        learner.solo_phase(i, ab.move, s, g, np.random.default_rng(i))
        path = greedy_rollout(learner, i, ab.move, s, g, 200)
        assert path[-1] == g and len(path) - 1 == bfs_steps(grid, grid.starts[i], grid.goals[i])
        # baseline: deterministic solo rewards, constant per (state, action)
        first = (s, learner.solo_act(i, s, explore=False))
        assert set(learner.baseline[i][first]) == {-1.0}
        assert all(len(set(w)) == 1 for w in learner.baseline[i].values())
        assert all(len(w) <= learner.config.window for w in learner.baseline[i].values())
    assert learner.stats() == {"marked": [0] * 4, "joint_entries": [0] * 4}


def _corridor_cq(config: CQConfig | None = None, seed: int = 0) -> CQLearner:
    """Agent 0 solo-trained on the corridor 0 -> 6 (agent 1 untrained)."""
    ab = GridworldAbstraction(CORRIDOR, 2)
    learner = CQLearner(2, ab.n_cells, config, rng=np.random.default_rng(seed))
    learner.solo_phase(0, ab.move, 0, 6, np.random.default_rng(seed))
    assert greedy_rollout(learner, 0, ab.move, 0, 6, 20) == list(range(7))
    return learner


def _walk(learner: CQLearner, spoiled: float, other: int = 5, collide_at: int = 3) -> None:
    """One greedy joint-phase walk of agent 0 along the corridor; agent 1 stands at ``other``.

    The step from ``collide_at`` to the right earns ``spoiled`` (a collision); every
    other step the solo reward.
    """
    cell = 0
    while cell != 6:
        joint = (cell, other)
        a = RIGHT  # the solo-optimal action, whatever the current Q-values say
        nxt = cell + 1
        r = 100.0 if nxt == 6 else (spoiled if cell == collide_at else -1.0)
        learner.observe(0, Transition(joint, a, r, (nxt, other), nxt == 6))
        cell = nxt
    learner.end_episode()


def test_cq_marks_spoiled_state_and_uses_joint_values_there():
    learner = _corridor_cq()
    W = learner.config.window
    for _ in range(W - 1):  # the window is not full yet: no test
        _walk(learner, spoiled=-11.0)
    assert learner.n_marked(0) == 0
    _walk(learner, spoiled=-11.0)
    assert learner.marked[0] == {3}  # only the spoiled state; unchanged rewards elsewhere
    assert learner.n_marked(1) == 0
    assert [(i, s, a) for i, s, a, _ in learner.mark_log] == [(0, 3, RIGHT)]
    assert learner.mark_log[0][3] == 0.0  # constant -11 against constant -1
    assert list(learner.q_joint[0]) == [(3, 5)]  # created by the update in the marked state
    assert learner.stats() == {"marked": [1, 0], "joint_entries": [1, 0]}
    local_before = learner.q[0, 3].copy()
    for _ in range(5):
        _walk(learner, spoiled=-11.0)
    # in the marked state the joint entry learns, the local row stays
    assert np.array_equal(learner.q[0, 3], local_before)
    assert learner.q_joint[0][(3, 5)][RIGHT] < local_before[RIGHT]
    # action selection there reads the joint row, for this joint state only
    learner.q_joint[0][(3, 5)][:] = [0.0, 0.0, 1e3, 0.0, 0.0]
    assert learner.act(0, (3, 5), explore=False) == DOWN
    assert learner.act(0, (3, 0), explore=False) == RIGHT  # no entry: the local row
    assert learner.act(0, (2, 5), explore=False) == RIGHT  # unmarked state
    # the update in marked (2 -> 3) bootstraps from the next joint entry
    q2 = learner.q[0, 2, RIGHT]
    learner.observe(0, Transition((2, 5), RIGHT, -1.0, (3, 5), False))
    a, g = learner.config.alpha, learner.config.gamma
    assert learner.q[0, 2, RIGHT] == pytest.approx(q2 + a * (-1.0 + g * 1e3 - q2))


def test_cq_significance_needs_frequent_collisions():
    # 2 collisions in the last 20 visits: p ~ 0.16 -> not marked;
    # 4 collisions: p ~ 0.04 < 0.05 -> marked
    learner = _corridor_cq()
    W = learner.config.window
    rewards = [-1.0] * (W - 2) + [-11.0] * 2
    for r in rewards:
        _walk(learner, spoiled=r)
    assert learner.n_marked(0) == 0
    for r in [-1.0, -1.0, -11.0, -11.0]:
        _walk(learner, spoiled=r)
    assert learner.marked[0] == {3}
    assert 0.03 < learner.mark_log[0][3] < 0.05


def test_cq_better_or_slightly_worse_rewards_do_not_mark():
    learner = _corridor_cq()
    for k in range(3 * learner.config.window):  # within the margin, or better
        _walk(learner, spoiled=-1.0 - (k % 2) * 3.0)
        _walk(learner, spoiled=50.0)
    assert learner.n_marked(0) == 0 and learner.n_joint_entries(0) == 0


def test_cq_never_tried_pairs_are_not_tested():
    learner = _corridor_cq()
    learner.baseline[0].pop((3, RIGHT))
    for _ in range(2 * learner.config.window):
        _walk(learner, spoiled=-11.0)
    assert learner.n_marked(0) == 0


def test_cq_frozen_local_table_variant():
    learner = _corridor_cq(CQConfig(learn_local_in_joint_phase=False))
    before = learner.q.copy()
    _walk(learner, spoiled=-1.0)
    assert np.array_equal(learner.q, before)


def test_cq_joint_phase_epsilon_schedule():
    c = CQConfig(joint_epsilon=0.2, joint_epsilon_decay=0.5, joint_epsilon_min=0.04)
    learner = _corridor_cq(c)
    assert learner.epsilon[0] < 1.0 and learner.epsilon[1] == 1.0  # solo decay is per agent
    learner.act(0, (0, 5))  # the first joint-phase call starts the joint phase
    assert learner.joint_phase and learner.epsilon == [0.2, 0.2]
    for _ in range(5):
        learner.end_episode()
    assert learner.epsilon == [0.04, 0.04]


def test_cq_penalty_extra_update_local_and_joint():
    learner = _corridor_cq(CQConfig(alpha=0.5, mark_on_intervention=False))
    learner.begin_joint_phase()
    g = learner.config.gamma
    q_up, v3 = learner.q[0, 3, UP], learner.q[0, 3].max()  # next state = this state
    learner.observe(0, Transition((3, 5), STAY, -1.0, (3, 5), False, proposed=UP, penalty=-10.0))
    assert learner.q[0, 3, UP] == pytest.approx(q_up + 0.5 * (-10.0 + g * v3 - q_up))
    for _ in range(60):  # terminal next state: the proposed action's value tends to the penalty
        learner.observe(
            0, Transition((5, 1), RIGHT, 100.0, (6, 1), True, proposed=LEFT, penalty=-10.0)
        )
    assert learner.q[0, 5, LEFT] == pytest.approx(-10.0, abs=1e-6)
    # in a marked state the joint entry gets the extra update
    learner.marked[0].add(2)
    learner.observe(0, Transition((2, 5), RIGHT, -1.0, (3, 5), True, proposed=UP, penalty=-10.0))
    row = learner.q_joint[0][(2, 5)]
    assert row[UP] == pytest.approx(learner.q[0, 2, UP] + 0.5 * (-10.0 - learner.q[0, 2, UP]))


def test_cq_intervention_marks_the_state_and_updates_the_joint_entry():
    learner = _corridor_cq(CQConfig(alpha=0.5))
    learner.begin_joint_phase()
    local = learner.q[0, 3].copy()
    learner.observe(0, Transition((3, 5), STAY, -1.0, (3, 5), False, proposed=UP, penalty=-10.0))
    assert 3 in learner.marked[0] and learner.mark_log[-1][:3] == (0, 3, UP)
    assert np.array_equal(learner.q[0, 3], local)  # the local row is untouched
    row = learner.q_joint[0][(3, 5)]
    assert row[UP] < local[UP] and row[STAY] != local[STAY]
    # the agent now acts on the joint entry in that joint state only
    assert learner._row(0, (3, 5)) is row
    assert np.shares_memory(learner._row(0, (3, 6)), learner.q)


def _mini_joint_env_run(seed: int, episodes: int = 150) -> CQLearner:
    """Two agents swap the corners of a 2x4 room: -1 a step, -10 per collision, +100 at goal."""
    grid = parse_map("name room\ngrid\n....\n....\n")
    ab = GridworldAbstraction(grid, 2)
    starts: tuple[int, ...] = (0, 7)
    goals: tuple[int, ...] = (7, 0)
    learner = CQLearner(2, ab.n_cells, rng=np.random.default_rng(seed))
    for i in range(2):
        learner.solo_phase(
            i,
            ab.move,
            starts[i],
            goals[i],
            np.random.default_rng(seed + i),
            episodes=150,
            max_steps=50,
        )
    for _ in range(episodes):
        joint = starts
        for _ in range(30):
            acts = [learner.act(i, joint) if joint[i] != goals[i] else STAY for i in range(2)]
            nxt = tuple(ab.move(c, a) for c, a in zip(joint, acts, strict=True))
            collide = nxt[0] == nxt[1] or (nxt[0] == joint[1] and nxt[1] == joint[0])
            for i in range(2):
                if joint[i] == goals[i]:
                    continue
                r = 100.0 if nxt[i] == goals[i] else -1.0
                learner.observe(
                    i, Transition(joint, acts[i], r - 10.0 * collide, nxt, nxt[i] == goals[i])
                )
            joint = nxt
            if joint == goals:
                break
        learner.end_episode()
    return learner


def test_cq_joint_phase_smoke_and_determinism():
    a, b = _mini_joint_env_run(5), _mini_joint_env_run(5)
    assert np.array_equal(a.q, b.q)
    assert a.marked == b.marked and a.mark_log == b.mark_log
    assert a.q_joint[0].keys() == b.q_joint[0].keys()
    assert all(
        np.array_equal(a.q_joint[i][k], b.q_joint[i][k]) for i in range(2) for k in a.q_joint[i]
    )
    assert sum(a.stats()["marked"]) > 0  # the collisions were detected
    for i in range(2):
        assert {s for j, s, _, _ in a.mark_log if j == i} == a.marked[i]
        assert all(k[i] in a.marked[i] for k in a.q_joint[i])  # joint entries only when marked
    c = _mini_joint_env_run(6)
    assert not np.array_equal(a.q, c.q)
