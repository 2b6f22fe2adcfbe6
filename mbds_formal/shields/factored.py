"""Factored shielding (ElSayed-Aly et al., AAMAS 2021): fixed regions, nothing across borders.

The map is padded with obstacle rows and columns to multiples of 3 and cut into
3 x 3 regions (``region_size``). Each region has one shield, handling the agents
currently inside it (at most ``capacity = 2``); it knows nothing about agents
outside. The padding cells are obstacles, so no agent ever stands on them and
the padding changes nothing but the region count (ISR 12, MIT 18, Pentagon 12,
SUNY 32).

A region's shield is a k-step shield for its handled agents (synthesized on the
cells they can reach, see :mod:`mbds_formal.shields.dynamic`), rebuilt when the
set of handled agents changes, when it expires (``k`` steps) or when the state
leaves it. A step is decided in two phases:

1. **Leaving (source region R).** R's shield picks, for its agents, the safe joint
   action nearest to their proposal among the joint actions ``b`` that are safe
   for R *and stay safe for R whichever of b's border crossings are refused* (the
   refused agents stay in place): R cannot know what its neighbours will answer.
2. **Entering (target region R').** The crossings of phase 1 are then decided
   in agent order by the region they enter, which considers only its own agents
   (their current cells and their phase-1 targets) and the crossings it has
   already granted. A crossing of an agent into cell ``c`` is granted iff

   - R' handles fewer than ``capacity`` agents, counting those it granted this
     step (an agent entering a full region is stopped);
   - no agent of R' stands on ``c`` now (even one about to leave: R' does not
     know whether its own leaving agents will be let in elsewhere);
   - no agent of R' moves to ``c``, and no crossing granted this step goes to ``c``.

   A refused crossing becomes *stay*. This is the conservative "waiting at the
   border": an agent following another across a border waits one step, although
   the joint move is safe.

Why it is safe: every agent ends in its own region (it stayed or moved inside)
or in a granted cell of the region it entered. Two agents of one region are kept
apart by that region's shield for every pattern of refusals (phase 1); a granted
cell is free of the target's agents now and next step and of other granted
agents (phase 2); a swap across a border would need a granted cell occupied now.
Hence, unlike dynamic shielding, a safe proposal may be changed: the property
that holds is "a proposal that is safe and crosses no border passes unchanged".

Spec files: a region shield carries the obligations of the agents it handles
that mention one agent only (bounded dwell, say); their automaton states are
tracked by the scheme and move with the agent from region to region. An
obligation over two or more agents that the built-in predicate does not imply
(a doorway mutex, an ordering between agents) could hold agents of two regions,
and no region shield knows the other's agents: it is refused, with a positioned
error that names it (use dynamic or centralized shielding for such specs). The
built-in collision and obstacle obligations are kept by the border protocol above.
"""

from __future__ import annotations

import itertools
from typing import ClassVar

from mbds_formal.envs.abstraction import Group, JointAction, State
from mbds_formal.envs.gridworld_abstraction import STAY, GridworldAbstraction
from mbds_formal.errors import ShieldError
from mbds_formal.ltl.spec import Spec
from mbds_formal.shields.dynamic import GroupSchemeSnapshots, ObligationWatch
from mbds_formal.shields.interface import EVERY, Capabilities
from mbds_formal.shields.kstep import check_duration, nearest
from mbds_formal.shields.local import GroupShield, GroupShieldFactory
from mbds_formal.shields.obligations import CompiledSpec, compile_spec
from mbds_formal.symbolic.backend import BackendName

__all__ = ["FactoredShielding"]

Region = int


class FactoredShielding(GroupSchemeSnapshots):
    """One shield per fixed ``region_size`` x ``region_size`` region (module docstring).

    Args:
        abstraction: a gridworld (states are over all agents).
        k: look-ahead horizon of the region shields (>= 1).
        region_size: side of a region (3 in the baseline).
        capacity: agents a region handles at most (2 in the baseline).
        terminal: the region shields' terminal condition.
        spec: a spec file (parsed or compiled) with single-agent obligations beyond the
            built-in predicate (module docstring).
        duration: steps a region shield is used before it is recomputed (default ``k``).
        cache: reuse region shields by relative configuration.
        backend: BDD backend.

    Attributes:
        padded_rows, padded_cols: the map size padded to multiples of ``region_size``.
        n_regions: how many regions.
        shields: ``region -> (handled agents, GroupShield, t)`` for non-empty regions.
        recomputes: region shields built; interventions: actions replaced;
        refused_entries: crossings refused in phase 2 (border waiting).

    Raises:
        ShieldError: not a gridworld, ``k < 1``, ``region_size < 1``, ``capacity < 1``, or
            a spec obligation over several agents (positioned, module docstring).
    """

    capabilities: ClassVar[Capabilities] = EVERY  # snapshot/restore, safe_actions, counters

    def __init__(
        self,
        abstraction: GridworldAbstraction,
        k: int,
        *,
        region_size: int = 3,
        capacity: int = 2,
        terminal: bool = False,
        spec: Spec | CompiledSpec | None = None,
        duration: int | None = None,
        cache: bool = True,
        backend: BackendName | None = None,
    ) -> None:
        if not isinstance(abstraction, GridworldAbstraction):
            raise ShieldError("factored shielding needs a GridworldAbstraction")
        if k < 1:
            raise ShieldError(f"the look-ahead k must be >= 1, not {k}")
        if region_size < 1 or capacity < 1:
            raise ShieldError(f"region size {region_size} and capacity {capacity} must be >= 1")
        self.abstraction = abstraction
        self.k = k
        self.region_size = region_size
        self.capacity = capacity
        self.terminal = terminal
        g = abstraction.grid
        self.padded_rows = -(-g.rows // region_size) * region_size
        self.padded_cols = -(-g.cols // region_size) * region_size
        self._region_cols = self.padded_cols // region_size
        self.n_regions = (self.padded_rows // region_size) * self._region_cols
        compiled = compile_spec(spec, abstraction) if isinstance(spec, Spec) else spec
        for o in compiled.coupling() if compiled is not None else []:
            raise ShieldError(
                f"factored shielding cannot place obligation {o.name}: it spans agents "
                f"{list(o.agents)}, who may stand in different regions, and a region shield "
                "knows only its own agents (use --scheme dynamic or central)",
                file=o.file,
                line=o.pos.line,
                column=o.pos.col,
            )
        self.spec = compiled
        self.duration = check_duration(k, duration)
        self.watch = ObligationWatch(compiled or CompiledSpec("", []), abstraction, k)
        self.factory = GroupShieldFactory(
            abstraction, k, terminal=terminal, cache=cache, backend=backend, spec=compiled
        )
        self.shields: dict[Region, tuple[Group, GroupShield, int]] = {}
        self.recomputes = self.interventions = self.refused_entries = 0

    def region(self, cell: int) -> Region:
        """The region of a cell index."""
        r, c = self.abstraction.cell_of(cell)
        return (r // self.region_size) * self._region_cols + c // self.region_size

    def counters(self) -> dict[str, int]:
        """Recomputes, cache hits, refused entries and interventions so far."""
        return {
            "recomputes": self.recomputes,
            "cache_hits": self.factory.cache_hits,
            "synthesized": self.factory.synthesized,
            "refused_entries": self.refused_entries,
            "interventions": self.interventions,
        }

    # ------------------------------------------------------------ shields
    def _cells(self, state: State) -> list[int]:
        if len(state) != self.abstraction.n_agents:
            raise ShieldError(
                f"a state of {len(state)} agents for {self.abstraction.n_agents} agents"
            )
        return [int(s[0]) for s in state]

    @staticmethod
    def _state(cells: list[int], group: Group) -> State:
        return tuple((cells[i],) for i in group)

    def _handled(self, cells: list[int]) -> dict[Region, Group]:
        out: dict[Region, list[int]] = {}
        for i, c in enumerate(cells):
            out.setdefault(self.region(c), []).append(i)
        for reg, agents in out.items():
            if len(agents) > self.capacity:
                raise ShieldError(
                    f"region {reg} holds agents {agents}: more than {self.capacity} "
                    "(factored shielding needs at most that many per region)"
                )
        return {reg: tuple(a) for reg, a in out.items()}

    def _reconstruct(self, cells: list[int]) -> dict[Region, Group]:
        self.watch.read(tuple((c,) for c in cells))
        handled = self._handled(cells)
        new: dict[Region, tuple[Group, GroupShield, int]] = {}
        for reg, group in sorted(handled.items()):
            mine = self._state(cells, group)
            hit = self.shields.get(reg)
            if hit is not None:
                g, gs, t = hit
                mem = self.watch.memory_of(gs)
                if g == group and t < self.duration and gs.covers(t, mine, mem):
                    new[reg] = hit
                    continue
            new[reg] = (group, self.factory.build(group, mine, self.watch.memory()), 0)
            self.recomputes += 1
        self.shields = new
        return handled

    def reset(self, state: State) -> None:
        """Start an episode in ``state``.

        Raises:
            ShieldError: the state is unsafe or a region holds more than ``capacity`` agents.
        """
        state = tuple(state)
        if not self.abstraction.is_safe(state):
            raise ShieldError(f"initial state {state} is not safe")
        self.shields = {}
        self.watch.reset(state)
        bad = self.watch.violations()
        if bad:
            raise ShieldError(f"initial state {state} violates {bad[0].name} ({bad[0].where()})")
        self._reconstruct(self._cells(state))

    # ------------------------------------------------------------ one step
    def _leaving(self, reg: Region, group: Group, cells: list[int], ok: frozenset) -> list:
        """Phase 1: the joint actions of ``ok`` that stay in ``ok`` for every refusal pattern."""
        ab = self.abstraction
        out = []
        for b in ok:
            crossing = [
                n
                for n, (i, a) in enumerate(zip(group, b, strict=True))
                if self.region(ab.move(cells[i], a)) != reg
            ]
            robust = True
            for size in range(1, len(crossing) + 1):
                for refused in itertools.combinations(crossing, size):
                    c = list(b)
                    for n in refused:
                        c[n] = STAY
                    if tuple(c) not in ok:
                        robust = False
                        break
                if not robust:
                    break
            if robust:
                out.append(b)
        return out

    def _robust(
        self, reg: Region, group: Group, gs: GroupShield, t: int, cells: list[int]
    ) -> frozenset[JointAction]:
        """Phase 1's candidates of a region: its safe joint actions that stay safe for every
        pattern of refused crossings (memoised per shield, time and cells).

        Raises:
            ShieldError: there is none.
        """
        mine = self._state(cells, group)
        mem = self.watch.memory_of(gs)
        memo = gs.memo()  # lives as long as the k-step shield
        key = ("robust", self.region_size, gs.view.position, t, mine, mem)
        hit = memo.get(key)
        if hit is None:
            ok = gs.allowed(t, mine, mem)
            hit = memo[key] = frozenset(self._leaving(reg, group, cells, ok))
        if not hit:
            raise ShieldError(f"no safe joint action for region {reg} (agents {group})")
        return hit

    def _entering(self, cells: list[int], handled: dict[Region, Group], out: list[int]) -> int:
        """Phase 2 on the phase-1 actions ``out`` (changed in place: refused crossings become
        ``STAY``); the number of refused crossings."""
        ab = self.abstraction
        granted: dict[Region, set[int]] = {}
        refused = 0
        for i in range(len(cells)):
            tgt = ab.move(cells[i], out[i])
            reg = self.region(tgt)
            if reg == self.region(cells[i]):
                continue
            own = handled.get(reg, ())
            now = {cells[j] for j in own}
            moving_to = {
                ab.move(cells[j], out[j])
                for j in own
                if self.region(ab.move(cells[j], out[j])) == reg
            }
            got = granted.setdefault(reg, set())
            if len(own) + len(got) < self.capacity and tgt not in now | moving_to | got:
                got.add(tgt)
            else:
                out[i] = STAY
                refused += 1
        return refused

    def safe_actions(self, state: State) -> tuple[frozenset[int], ...]:
        """Per agent, the actions it has in some joint proposal that :meth:`step` would execute
        unchanged in ``state`` now (see :class:`~mbds_formal.shields.interface.MaskingShielding`),
        border logic included: an action whose crossing would be refused is not in the set.

        A proposal passes unchanged iff every region's part is one of its phase-1
        candidates and phase 2 refuses no crossing. Letting every other region stay is
        the most permissive context for a region's crossings (an entered region's agents
        then occupy only their current cells, and no other agent enters), and ``stay``
        is a candidate of every region with a safe joint action; so agent ``i``'s set is
        the projection of the candidates ``b`` of its region that phase 2 accepts in full
        while everyone else stays. Does not advance the clock; it reconstructs the region
        shields as :meth:`step` would (idempotent).

        Raises:
            ShieldError: malformed input, or a region shield has no safe joint action.
        """
        cells = self._cells(tuple(state))
        handled = self._reconstruct(cells)
        robust = {
            reg: self._robust(reg, group, gs, t, cells)
            for reg, (group, gs, t) in self.shields.items()
        }
        stays = {reg: (STAY,) * len(self.shields[reg][0]) in cands for reg, cands in robust.items()}
        sets: list[set[int]] = [set() for _ in cells]
        for reg, (group, _gs, _t) in self.shields.items():
            others = [r for r in robust if r != reg]
            if all(stays[r] for r in others):
                contexts: list[list[int]] = [[STAY] * len(cells)]
            else:  # not reached with the built-in games (stay is always safe there)
                contexts = []
                for combo in itertools.product(*(sorted(robust[r]) for r in others)):
                    ctx = [STAY] * len(cells)
                    for r, b in zip(others, combo, strict=True):
                        for i, a in zip(self.shields[r][0], b, strict=True):
                            ctx[i] = a
                    contexts.append(ctx)
            for b in robust[reg]:
                if all(a in sets[i] for i, a in zip(group, b, strict=True)):
                    continue
                for ctx in contexts:
                    out = list(ctx)
                    for i, a in zip(group, b, strict=True):
                        out[i] = a
                    if self._entering(cells, handled, out) == 0:
                        for i, a in zip(group, b, strict=True):
                            sets[i].add(a)
                        break
        return tuple(frozenset(s) for s in sets)

    def step(self, state: State, proposed: JointAction) -> tuple[JointAction, tuple[bool, ...]]:
        """The executed joint action and the per-agent "replaced" flags (module docstring).

        Raises:
            ShieldError: malformed input, or a region shield has no safe joint action.
        """
        cells = self._cells(tuple(state))
        proposed = tuple(proposed)
        if len(proposed) != len(cells):
            raise ShieldError(f"a joint action of {len(proposed)} actions for {len(cells)} agents")
        handled = self._reconstruct(cells)
        out = list(proposed)
        # phase 1: every region decides for its own agents
        for reg, (group, gs, t) in self.shields.items():
            robust = self._robust(reg, group, gs, t, cells)
            prop = tuple(proposed[i] for i in group)
            choice = nearest(prop, robust, gs.shield.game.ranks)
            for i, a in zip(group, choice, strict=True):
                out[i] = a
        # phase 2: the entered regions decide the crossings, in agent order
        refused = self._entering(cells, handled, out)
        self.refused_entries += refused
        self.shields = {reg: (g, gs, t + 1) for reg, (g, gs, t) in self.shields.items()}
        self.watch.pending = True
        flags = tuple(p != a for p, a in zip(proposed, out, strict=True))
        self.interventions += sum(flags)
        return tuple(out), flags
