"""Static stability of every intermediate structure of a plan, under gravity and the press.

The force model is StableLego's (Liu et al., "StableLego: Stability Analysis of Block
Stacking Assembly", RA-L 2024; ``intelligent-control-lab/StableLego``,
``py_scripts/stabiliy_analysis.py``, the analysis BrickGPT runs): every brick is a rigid
body in static equilibrium (force and torque balance), held by the forces at its stud
connections: the lower brick (or the plate) pushes up on the upper one where they touch,
without limit, and pulls it down at each stud, the stud's clutch, at most the stud's
capacity. A structure stands if some distribution of those forces balances every brick
with no clutch force above its capacity.

Where we follow it and where we differ (``docs/stability.md``):

* the loads are vertical (the bricks' weights and the tool's press, straight down), so
  only the vertical force and the two tilting torques of each brick are balanced; the
  horizontal knob and side forces StableLego also carries are left out, which can only
  raise the loads found (a conservative simplification);
* the push of a lower brick acts at the corners of the two bricks' overlap (its contact
  face: the rectangle of studs they share), the clutch at the centre of each shared stud;
  StableLego puts both on three or four points per stud, a quarter stud off its centre;
* StableLego penalises imbalance in its objective and needs Gurobi (its complementarity
  constraints make it a MIQCP); here equilibrium is exact and the program is a linear
  program: minimise ``t``, the highest clutch force as a share of the capacity (push and
  clutch at one point cancel, so their complementarity is not needed). HiGHS solves it
  (``scipy.optimize.linprog(method="highs")``).

Per step of the build order, with the brick being placed pressed at its engaged knob pair
(``press_force_n``; a 1x1 at its knob, ``press_force_single_n``): ``max_load``, the ``t``
of that structure under gravity and the press; ``stable``, whether it stands under
gravity alone (``t <= 1``); ``needs_support``, whether the press needs a hold below
(stable, but ``t > 1`` with the press). Disassembly: the structure before each removal,
pressed where the tool engages the brick it removes; stable after the removal.

The structures of a plan are prefixes of one ordering of the bricks, and every stud
connection appears with the later of its two bricks: the constraint matrix is built once
and each step solves a leading block of it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from eif_exec.core.bricks import BrickType, Cell, to_board
from eif_exec.core.cancel import checkpoint
from eif_exec.core.errors import PlanError, SourceIssue
from eif_exec.plan.checks import Site, assembly_report, check_disassembly
from eif_exec.plan.expand import PlacedBrick, ResolvedPlan

if TYPE_CHECKING:  # scipy is imported where a program is built: not by every compile
    from scipy import sparse

GRAVITY_M_S2 = 9.81

STUD_CAPACITY_N = 6.5
"""The most one stud's clutch holds against being pulled out, in newtons. Calibrated on the
lab's support decisions (``benchmarks/bench_stability.py``, ``docs/stability.md``): with the
15 N press, every capacity from 5.6 N to 7.5 N gives the same decisions on the three tasks
that carry them (the best there is); 6.5 N lies inside. StableLego's default is 100 g-force
(0.98 N) per contact point, three or four points a stud (2.9 to 3.9 N a stud), for static
loads without a press."""

PRESS_FORCE_N = 15.0
"""The press on a knob pair (``MotionConfig.press_force_n``)."""

PRESS_FORCE_SINGLE_N = 10.0
"""The press on a single knob, a 1x1 (``MotionConfig.press_force_single_n``)."""

MASS_G: dict[str, float] = {
    "1x1": 0.45, "1x2": 0.80, "1x3": 1.15, "1x4": 1.50, "1x6": 2.30, "1x8": 3.08,
    "1x10": 3.80, "1x12": 4.60, "1x16": 6.10, "2x2": 1.15, "2x3": 1.70, "2x4": 2.20,
    "2x6": 3.28, "2x8": 4.40, "2x10": 5.40,
}  # fmt: skip
"""Brick masses in grams: the lab's ``lego_library.json`` where it lists the type (1x2, 1x4,
1x6, 1x8, 2x4, 2x6), else about 0.37 g a stud for a 1-wide brick and 0.27 g for a 2-wide
one, as those are. Gravity is three orders below the press: these only matter for tall
overhangs standing alone."""


@dataclass(frozen=True)
class StabilityModel:
    """The constants of the analysis (``docs/stability.md`` says where they come from)."""

    stud_capacity_n: float = STUD_CAPACITY_N
    press_force_n: float = PRESS_FORCE_N
    press_force_single_n: float = PRESS_FORCE_SINGLE_N
    gravity_m_s2: float = GRAVITY_M_S2
    push_inset_studs: float = 0.0
    """How far inside the edge of two bricks' contact face the lower one pushes (studs): 0
    here, the face's corners; StableLego's contact points lie a quarter stud off each
    stud's centre (0.25: the face's edge a quarter stud in), which ``bench_stability``
    compares (``docs/stability.md``)."""
    point_capacity_n: float | None = None
    """StableLego's contact model instead: the lower brick pushes and the stud clutches at
    each of StableLego's contact points (``stablelego_points``: three or four a stud), each
    clutch at most this (StableLego's ``T``, 100 g-force: ``POINT_CAPACITY_N``, as in the
    lab's planner, APEX-MR ``src/python/config.json``); ``push_inset_studs`` and
    ``stud_capacity_n`` do not apply. None: ours (the contact face's corners and one
    clutch a stud of ``stud_capacity_n``)."""

    def __post_init__(self) -> None:
        names = ["stud_capacity_n", "press_force_n", "press_force_single_n"]
        if self.point_capacity_n is not None:
            names.append("point_capacity_n")
        for name in names:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of newtons, not {value}")
        if not 0 <= self.push_inset_studs < 0.5:
            raise ValueError(f"push_inset_studs must be in [0, 0.5), not {self.push_inset_studs}")

    @property
    def unit_n(self) -> float:
        """The force the program counts loads in: one clutch force's capacity."""
        return self.stud_capacity_n if self.point_capacity_n is None else self.point_capacity_n

    @property
    def capacity_text(self) -> str:
        if self.point_capacity_n is None:
            return f"{self.stud_capacity_n:g} N"
        return f"{self.point_capacity_n:.2f} N a contact point (StableLego's, 3 or 4 a stud)"


POINT_CAPACITY_N = 0.1 * GRAVITY_M_S2
"""StableLego's clutch capacity at one contact point: 100 g-force (its ``T``, in grams;
APEX-MR's ``src/python/config.json`` ``"T": 100``, ``T_ = T / 1000 * g``)."""

LAB_PRESS_FORCE_N = 2.2 * GRAVITY_M_S2
"""The press the lab's planner checks each step under (APEX-MR ``lego_assignment.cpp``
``checkStability``): a 1x2 "press brick" (``brick_id`` 90, mass 2.2 kg in its
``src/python/lego_library.json``) on the pressed brick's top at its press point."""


@dataclass(frozen=True)
class StepStability:
    """One step of the build order: the brick placed (or removed) and what its press does."""

    brick: str
    stable: bool
    """The structure after this step stands under gravity alone."""
    needs_support: bool
    """The press on this brick needs a hold below (stable, but over capacity pressed)."""
    max_load: float | None
    """The highest stud clutch force under gravity and the press, as a share of the stud
    capacity (None: the brick cannot be placed, ``error`` says why): exact where it is over
    1, an upper bound below (``_Analysis``: the gravity load so far, the press analysed on
    the bricks near it)."""
    gravity_load: float | None = None
    """The same under gravity alone."""
    joint: tuple[str, str] | None = None
    """The most loaded connection pressed: (upper brick, lower brick or ``plate``)."""
    stud: tuple[int, int, int] | None = None
    """Its most loaded stud: board x, y and the upper brick's layer."""
    press: tuple[float, float] | None = None
    """Where the tool presses, in studs on the board (a pair's midpoint, a knob's centre)."""
    hold: tuple[int, int, int] | None = None
    """Where a support would hold (needs_support): a stud and the layer of the brick there,
    whose underside the pusher pushes up on (``_Analysis._holds``: of the studs nearest the
    press on each brick under the pressed one with nothing under them, the one that
    relieves the press most); None: no hold seats it (its press needs another grasp)."""
    error: str | None = None
    grasp: int | None = None
    """The knob pair the compiler chose instead of the plan's default, so that the press
    needs no support (``analyse_assembly(regrasp=True)``); None: the plan's grasp."""
    held_load: float | None = None
    """A press that needs support: the highest stud load with a pusher at ``hold`` (pushing
    up on that brick's underside below the stud)."""

    def as_row(self) -> dict[str, object]:
        """The row ``eif-exec stability --json`` prints."""
        row: dict[str, object] = {
            "brick": self.brick,
            "stable": self.stable,
            "needs_support": self.needs_support,
            "max_load": _share(self.max_load),
        }
        if self.error is not None:
            row["error"] = self.error
            return row
        row["gravity_load"] = _share(self.gravity_load)
        if self.joint is not None:
            row["joint"] = list(self.joint)
        if self.stud is not None:
            row["stud"] = list(self.stud)
        if self.hold is not None:
            row["hold"] = list(self.hold)
        if self.grasp is not None:
            row["grasp"] = self.grasp
        if self.held_load is not None:
            row["held_load"] = _share(self.held_load)
        return row


def _load(r: StepStability) -> float:
    """Its ``max_load``, none (no balance) the highest: a pair whose press goes straight down
    (0) is the least loaded, not the most."""
    return math.inf if r.max_load is None else r.max_load


def _held(r: StepStability) -> float:
    return math.inf if r.held_load is None else r.held_load


def _share(load: float | None) -> float | None:
    """A load share for JSON: rounded; none that balances (infinite) is null."""
    return None if load is None or not math.isfinite(load) else round(load, 4)


@dataclass(slots=True)
class _Body:
    brick: PlacedBrick
    cx: float
    cy: float
    weight: float  # in stud capacities


@dataclass
class _System:
    """The equilibrium rows of every brick and the force columns of every connection, for
    the whole ordering; a structure of the first ``n`` bodies uses a leading block."""

    bodies: list[_Body]
    a_eq: sparse.csc_matrix
    """Rows 3i..3i+2: brick i's vertical force, torque about y-parallel and x-parallel axes
    through its centre. Column 0 is ``t``; then per connection its four push corners and
    its clutch studs (in stud capacities)."""
    body_cols: np.ndarray
    """Columns in use once the first i+1 bodies stand."""
    body_clutch: np.ndarray
    """Clutch forces in use once the first i+1 bodies stand."""
    clutch_col: np.ndarray
    """The column of each clutch force."""
    clutch_joint: list[tuple[int, int, Cell]] = field(default_factory=list)
    """Per clutch force: upper body, lower body (-1: the plate), stud."""
    below: list[list[tuple[int, float, float, float, float]]] = field(default_factory=list)
    """Per body, its connections to bodies under it: (lower body or -1, x0, x1, y0, y1)."""
    col_upper: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    col_lower: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """Per column, the connection's upper and lower body (-1: the plate; column 0: -1)."""
    col_clutch: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """Per column, its index in ``clutch_col`` (-1: a push or ``lam``)."""


def stablelego_points(upper: BrickType) -> tuple[tuple[float, float], ...]:
    """StableLego's contact points of a stud, from its centre (board x, y in studs), by the
    brick the stud holds (``stabiliy_analysis.py``, the lab planner's
    ``stability_analysis_graph_input.py``): four a quarter stud out along x and y under a
    1-wide brick; under a 2-wide one three, (+1/8, -1/8), (-1/4, 0), (+1/8, +1/8)."""
    if min(upper.size(0)) < 2:
        return ((0.0, -0.25), (-0.25, 0.0), (0.0, 0.25), (0.25, 0.0))
    return ((0.125, -0.125), (-0.25, 0.0), (0.125, 0.125))


def _system(bodies: list[_Body], inset: float = 0.0, points: bool = False) -> _System:
    """Connections of each body to those before it (the later body of a connection owns it);
    ``points``: StableLego's contact points (``stablelego_points``) instead of the contact
    face's corners (pushed in by ``inset``) and the studs' centres."""
    from scipy import sparse

    occ: dict[tuple[int, int, int], int] = {}
    rows: list[int] = []
    cols: list[int] = []
    vals: list[float] = []
    clutch_col: list[int] = []
    clutch_joint: list[tuple[int, int, Cell]] = []
    body_cols: list[int] = []
    body_clutch: list[int] = []
    below: list[list[tuple[int, float, float, float, float]]] = [[] for _ in bodies]
    owners: list[tuple[int, int]] = [(-1, -1)]
    col = 1

    def add(body: int, column: int, x: float, y: float, sign: float) -> None:
        b = bodies[body]
        rows.extend((3 * body, 3 * body + 1, 3 * body + 2))
        cols.extend((column, column, column))
        vals.extend((sign, sign * (x - b.cx), sign * (y - b.cy)))

    for i, body in enumerate(bodies):
        checkpoint()
        b = body.brick
        for cell in b.cells:
            occ[(*cell, b.layer)] = i
        # this body's connections: to bodies before it, below it and above it
        partners: dict[int, list[Cell]] = {}
        for cell in b.cells:
            for dl in (-1, 1):
                j = occ.get((*cell, b.layer + dl))
                if j is not None and j < i:
                    partners.setdefault(j if dl < 0 else -2 - j, []).append(cell)
            if b.layer == 1:
                partners.setdefault(-1, []).append(cell)
        for key, cells in partners.items():
            if key <= -2:  # a body above this one, placed before it
                upper, lower = -2 - key, i
            else:
                upper, lower = i, key
            xs = [c[0] for c in cells]
            ys = [c[1] for c in cells]
            x0, x1, y0, y1 = min(xs), max(xs) + 1, min(ys), max(ys) + 1
            if points:  # StableLego's: push and clutch at each of its points of each stud
                # (the stud centres' rectangle lies inside their hull: for the shortcut)
                below[upper].append((lower, x0 + 0.5, x1 - 0.5, y0 + 0.5, y1 - 0.5))
                offsets = stablelego_points(bodies[upper].brick.type)
                for cx, cy in cells:
                    for dx, dy in offsets:
                        x, y = cx + 0.5 + dx, cy + 0.5 + dy
                        add(upper, col, x, y, 1.0)
                        if lower >= 0:
                            add(lower, col, x, y, -1.0)
                        owners.append((upper, lower))
                        add(upper, col + 1, x, y, -1.0)
                        if lower >= 0:
                            add(lower, col + 1, x, y, 1.0)
                        clutch_col.append(col + 1)
                        clutch_joint.append((upper, lower, (cx, cy)))
                        owners.append((upper, lower))
                        col += 2
                continue
            below[upper].append((lower, x0 + inset, x1 - inset, y0 + inset, y1 - inset))
            for x, y in ((x0 + inset, y0 + inset), (x1 - inset, y0 + inset),
                         (x0 + inset, y1 - inset), (x1 - inset, y1 - inset)):  # fmt: skip
                add(upper, col, x, y, 1.0)  # the lower one pushes the upper one up
                if lower >= 0:
                    add(lower, col, x, y, -1.0)
                owners.append((upper, lower))
                col += 1
            for cx, cy in cells:
                add(upper, col, cx + 0.5, cy + 0.5, -1.0)  # the clutch pulls it down
                if lower >= 0:
                    add(lower, col, cx + 0.5, cy + 0.5, 1.0)
                clutch_col.append(col)
                clutch_joint.append((upper, lower, (cx, cy)))
                owners.append((upper, lower))
                col += 1
        body_cols.append(col)
        body_clutch.append(len(clutch_col))
    n = len(bodies)
    a_eq = sparse.csc_matrix((vals, (rows, cols)), shape=(3 * n, col))
    own = np.asarray(owners, dtype=np.int64).reshape(-1, 2)
    col_clutch = np.full(col, -1, dtype=np.int64)
    col_clutch[np.asarray(clutch_col, dtype=np.int64)] = np.arange(len(clutch_col))
    return _System(
        bodies, a_eq, np.asarray(body_cols), np.asarray(body_clutch),
        np.asarray(clutch_col, dtype=np.int64), clutch_joint, below,
        own[:, 0].copy(), own[:, 1].copy(), col_clutch,
    )  # fmt: skip


@dataclass(frozen=True)
class _Solution:
    t: float
    critical: int | None = None
    """The clutch force whose capacity limits the structure most (the largest shadow price
    of its bound), an index into ``clutch_joint``; None when no clutch force is needed."""


def _solve(
    s: _System,
    n: int,
    press: tuple[int, float, float, float] | None,
    holds: Sequence[tuple[int, float, float]] = (),
) -> _Solution:
    """The least highest clutch load of the first ``n`` bodies under gravity and ``press``
    (body, x, y, force in capacities), with a pusher under each of ``holds`` (body, x, y:
    pushing up on its underside there, as hard as it takes).

    Solved as its gauge: the largest multiple ``lam`` of the loads that the connections
    carry with every clutch force at most one capacity (bounds, not rows), ``t = 1/lam``:
    the least highest load scales with the loads (the program is homogeneous)."""
    from scipy import optimize, sparse

    cols = int(s.body_cols[n - 1])
    b = np.zeros(3 * n)
    for i in range(n):
        b[3 * i] = s.bodies[i].weight  # A x = -loads: the weight pulls down
    if press is not None:
        i, x, y, f = press
        body = s.bodies[i]
        b[3 * i] += f
        b[3 * i + 1] += f * (x - body.cx)
        b[3 * i + 2] += f * (y - body.cy)
    pushers = np.zeros((3 * n, len(holds)))
    for j, (i, x, y) in enumerate(holds):
        body = s.bodies[i]
        pushers[3 * i : 3 * i + 3, j] = (1.0, x - body.cx, y - body.cy)
    a_eq = sparse.hstack(
        [sparse.csc_matrix(-b.reshape(-1, 1)), s.a_eq[: 3 * n, 1:cols],
         sparse.csc_matrix(pushers)],
        format="csc",
    )  # fmt: skip
    m = cols + len(holds)
    c = np.zeros(m)
    c[0] = -1.0
    upper = np.full(m, np.inf)
    upper[0] = LAMBDA_MAX
    k = int(s.body_clutch[n - 1])
    upper[s.clutch_col[:k]] = 1.0
    res = optimize.linprog(
        c, A_eq=a_eq, b_eq=np.zeros(3 * n), bounds=np.stack([np.zeros(m), upper], 1),
        method="highs",
    )  # fmt: skip
    if res.status != 0:
        return _Solution(math.inf)
    lam = float(res.x[0])
    if lam <= 0:
        return _Solution(math.inf)
    if lam >= LAMBDA_MAX * (1 - 1e-9) or not k:
        return _Solution(0.0)
    prices = np.abs(np.asarray(res.upper.marginals)[s.clutch_col[:k]])
    return _Solution(1.0 / lam, int(np.argmax(prices)))


def _solve_press_local(
    s: _System, n: int, keep: np.ndarray, press: tuple[int, float, float, float]
) -> _Solution:
    """The least highest clutch load under ``press`` alone (no weights), carried by the
    bodies ``keep`` of the first ``n`` only: an upper bound of the whole structure's (its
    forces, zero elsewhere, balance the whole structure too)."""
    from scipy import optimize, sparse

    cols = int(s.body_cols[n - 1])
    index = np.flatnonzero(keep[:n])
    where = np.full(n, -1, dtype=np.int64)
    where[index] = np.arange(len(index))
    upper_b, lower_b = s.col_upper[:cols], s.col_lower[:cols]
    ok = np.zeros(cols, dtype=bool)
    ok[1:] = keep[upper_b[1:]] & ((lower_b[1:] < 0) | keep[np.maximum(lower_b[1:], 0)])
    ok[0] = True
    used = np.flatnonzero(ok)
    rows = np.sort(np.concatenate([3 * index, 3 * index + 1, 3 * index + 2]))
    i, x, y, f = press
    body = s.bodies[i]
    b = np.zeros(3 * n)
    b[3 * i], b[3 * i + 1], b[3 * i + 2] = f, f * (x - body.cx), f * (y - body.cy)
    b = b[rows]
    a = s.a_eq[rows][:, used[1:]]
    a_eq = sparse.hstack([sparse.csc_matrix(-b.reshape(-1, 1)), a], format="csc")
    m = len(used)
    c = np.zeros(m)
    c[0] = -1.0
    upper = np.full(m, np.inf)
    upper[0] = LAMBDA_MAX
    clutch = s.col_clutch[used]
    upper[clutch >= 0] = 1.0
    res = optimize.linprog(
        c, A_eq=a_eq, b_eq=np.zeros(len(rows)), bounds=np.stack([np.zeros(m), upper], 1),
        method="highs",
    )  # fmt: skip
    if res.status != 0 or float(res.x[0]) <= 0:
        return _Solution(math.inf)
    lam = float(res.x[0])
    if lam >= LAMBDA_MAX * (1 - 1e-9) or not np.any(clutch >= 0):
        return _Solution(0.0)
    prices = np.abs(np.asarray(res.upper.marginals))
    prices[clutch < 0] = -1.0
    return _Solution(1.0 / lam, int(clutch[int(np.argmax(prices))]))


LOCAL_RADIUS_STUDS = 6.0
"""A press is first analysed on the bricks under the pressed one within this distance of the
press (``_Analysis.step``)."""

LAMBDA_MAX = 1e4
"""Loads this many times the real ones carried within capacity count as needing no clutch
(a load under 0.01 % of capacity: reported as 0)."""


def _body(b: PlacedBrick, model: StabilityModel) -> _Body:
    sx, sy = b.type.size(b.rot)
    weight_n = MASS_G.get(b.type.name, 0.3 * sx * sy) / 1000 * model.gravity_m_s2
    return _Body(b, b.x + sx / 2, b.y + sy / 2, weight_n / model.unit_n)


def press_point(b: PlacedBrick, pair: int | None) -> tuple[float, float]:
    """Where the tool presses on ``b``, in board studs: the midpoint of its engaged knob
    pair, or (a 1x1) its knob's centre."""
    if pair is None:
        (x, y) = b.cells[0]
        return (x + 0.5, y + 0.5)
    cells = [to_board(c, b.x, b.y, b.rot) for c in b.type.pair_cells(pair)]
    return (
        sum(c[0] for c in cells) / len(cells) + 0.5,
        sum(c[1] for c in cells) / len(cells) + 0.5,
    )


def press_force_n(t: BrickType, model: StabilityModel) -> float:
    return model.press_force_single_n if t.pair_count == 0 else model.press_force_n


class _Analysis:
    """The steps of one ordering of bodies, each a structure of its first bodies.

    A load that goes straight down through pushes alone (``_straight_down``) needs no
    clutch, so it adds nothing to the least highest clutch load (the program's value is
    subadditive in the loads and never rises as bricks are added): such a step solves no
    program. ``gravity`` is the highest clutch load under gravity found so far, an upper
    bound for the structure now; a brick whose weight does not go straight down solves it
    again exactly."""

    def __init__(self, bodies: list[_Body], model: StabilityModel) -> None:
        self.model = model
        self.s = _system(bodies, model.push_inset_studs, model.point_capacity_n is not None)
        self.gravity = 0.0
        self.programs = 0
        """Linear programs solved."""
        self._down: dict[tuple[int, float, float], bool] = {}
        """``_straight_down``'s answers by (body, x, y)."""

    def settle(self, n: int) -> None:
        """The structure of the first ``n`` bodies under gravity, exactly (the start)."""
        if n and any(not self._straight_down(i, *self._centre(i)) for i in range(n)):
            self.gravity = self._solve(n, None).t

    def _solve(self, n: int, press: tuple[int, float, float, float] | None) -> _Solution:
        self.programs += 1
        return _solve(self.s, n, press)

    def _centre(self, i: int) -> tuple[float, float]:
        b = self.s.bodies[i]
        return (b.cx, b.cy)

    def _straight_down(self, i: int, x: float, y: float) -> bool:
        """A vertical load on body ``i`` at (x, y) reaches the plate through pushes alone:
        (x, y) lies in a contact face under it, and so on down to the plate. A search over
        the bodies below, not a recursion: a column of thousands of bricks is a plan too.
        Each answer is kept (the contacts never change), so the next brick up stops at the
        one below instead of walking the column again."""
        known = self._down
        if (i, x, y) in known:
            return known[i, x, y]
        todo, seen, found = [i], {i}, False
        while todo and not found:
            for lower, x0, x1, y0, y1 in self.s.below[todo.pop()]:
                if not (x0 <= x <= x1 and y0 <= y <= y1):
                    continue
                if lower < 0 or known.get((lower, x, y)):
                    found = True
                    break
                if lower not in seen and (lower, x, y) not in known:  # known False: no way
                    seen.add(lower)
                    todo.append(lower)
        known[i, x, y] = found
        return found

    def _near_below(self, body: int, px: float, py: float, n: int) -> np.ndarray:
        """``body`` and the bodies under it (through connections down) whose footprint
        comes within ``LOCAL_RADIUS_STUDS`` of the press, of the first ``n``."""
        s, r = self.s, LOCAL_RADIUS_STUDS
        keep = np.zeros(len(s.bodies), dtype=bool)
        keep[body] = True
        todo = [body]
        while todo:
            i = todo.pop()
            for lower, *_ in s.below[i]:
                if lower < 0 or lower >= n or keep[lower]:
                    continue
                b = s.bodies[lower].brick
                sx, sy = b.type.size(b.rot)
                dx = max(b.x - px, 0.0, px - (b.x + sx))
                dy = max(b.y - py, 0.0, py - (b.y + sy))
                if dx <= r and dy <= r:
                    keep[lower] = True
                    todo.append(lower)
        return keep

    def step(self, body: int, pair: int | None, pressed_n: int, after_n: int) -> StepStability:
        """Press body ``body`` in the structure of the first ``pressed_n`` bodies; stability
        of the first ``after_n`` (the structure once the step is done: ``pressed_n`` when
        placing, one fewer when removing)."""
        s, model = self.s, self.model
        b = s.bodies[body].brick
        px, py = press_point(b, pair)
        force = press_force_n(b.type, model) / model.unit_n
        if after_n < pressed_n:  # a removal: the structure after it, from scratch
            self.gravity = self._solve(after_n, None).t if after_n else 0.0
        elif not self._straight_down(body, *self._centre(body)):
            self.gravity = self._solve(after_n, None).t
        gravity = self.gravity
        if self._straight_down(body, px, py):
            pressed = _Solution(gravity)  # at most the gravity load: the press adds none
        else:
            # first an upper bound on the bricks under the pressed one nearby (gravity load
            # plus the press alone there: the value is subadditive); where it is over the
            # capacity, the whole structure exactly
            self.programs += 1
            local = _solve_press_local(
                s, pressed_n, self._near_below(body, px, py, pressed_n), (body, px, py, force)
            )
            if gravity + local.t <= 1.0:
                pressed = _Solution(gravity + local.t, local.critical)
            else:
                pressed = self._solve(pressed_n, (body, px, py, force))
        stable = gravity <= 1.0 + 1e-9
        needs = stable and pressed.t > 1.0 + 1e-9
        joint = stud = hold = None
        if pressed.critical is not None:
            upper, lower, (sx, sy) = s.clutch_joint[pressed.critical]
            name = "plate" if lower < 0 else s.bodies[lower].brick.id
            joint = (s.bodies[upper].brick.id, name)
            stud = (sx, sy, s.bodies[upper].brick.layer)
        held_load = None
        if needs:
            for lower, hx, hy, layer in self._holds(body, px, py, pressed_n):
                self.programs += 1
                t = _solve(s, pressed_n, (body, px, py, force), [(lower, hx + 0.5, hy + 0.5)]).t
                if held_load is None or t < held_load:
                    held_load, hold = t, (hx, hy, layer)
        return StepStability(
            b.id, stable, needs, pressed.t, gravity, joint, stud, (px, py), hold,
            held_load=held_load,
        )  # fmt: skip

    def _holds(self, body: int, px: float, py: float, n: int) -> list[tuple[int, int, int, int]]:
        """Where a pusher could hold for a press on ``body`` (lower body, stud x, y, that
        body's layer): the stud nearest the press on each brick under ``body``, with
        nothing under it (a pusher comes up from below; nothing goes under a brick on the
        plate). Not under ``body`` itself: the press must seat it on the brick below."""
        s = self.s
        taken = {(*c, s.bodies[i].brick.layer) for i in range(n) for c in s.bodies[i].brick.cells}
        found: list[tuple[int, int, int, int]] = []
        for group in ([lo] for lo, *_ in s.below[body] if lo >= 0):
            best: tuple[float, tuple[int, int, int, int]] | None = None
            for i in group:
                b = s.bodies[i].brick
                if b.layer < 2:
                    continue
                for cx, cy in b.cells:
                    if (cx, cy, b.layer - 1) in taken:
                        continue
                    d = math.hypot(cx + 0.5 - px, cy + 0.5 - py)
                    if best is None or d < best[0]:
                        best = (d, (i, cx, cy, b.layer))
            if best is not None:
                found.append(best[1])
        return found


def analyse_assembly(
    existing: Sequence[PlacedBrick],
    sites: Sequence[Site],
    model: StabilityModel | None = None,
    *,
    regrasp: bool = False,
) -> list[StepStability]:
    """Each site's step, in build order, onto ``existing``.

    ``regrasp``: a press that needs support on a brick whose grasp the plan left to the
    compiler (``PlacedBrick.grasp_given``) is tried at the brick's other knob pairs, and
    the site takes the least loaded if its press needs none (``Site.grasp_pair`` is changed;
    the step's ``grasp`` says so); where every pair needs a hold and the hold does not
    relieve this one (``held_load`` over capacity), the pair a hold relieves best."""
    model = model or StabilityModel()
    bodies = [_body(b, model) for b in existing] + [_body(s.brick, model) for s in sites]
    if not sites:
        return []
    a = _Analysis(bodies, model)
    first = len(existing)
    a.settle(first)
    out = []
    for i, site in enumerate(sites):
        checkpoint()
        n = first + i + 1
        row = a.step(first + i, site.grasp_pair, n, n)
        b = site.brick
        if regrasp and row.needs_support and not b.grasp_given and site.grasp_pair is not None:
            tried = [a.step(first + i, k, n, n) for k in range(b.type.pair_count)]
            k = min(range(len(tried)), key=lambda j: _load(tried[j]))
            if not tried[k].needs_support:
                site.grasp_pair = k
                row = replace(tried[k], grasp=k)
            else:  # a hold is needed at every pair: the pair a hold relieves best
                k = min(range(len(tried)), key=lambda j: _held(tried[j]))
                if _held(row) > 1.0 and _held(tried[k]) <= 1.0:
                    site.grasp_pair = k
                    row = replace(tried[k], grasp=k)
        out.append(row)
    return out


def analyse_disassembly(
    existing: Sequence[PlacedBrick], sites: Sequence[Site], model: StabilityModel | None = None
) -> list[StepStability]:
    """Each removal in order: the structure before it pressed where the tool engages the
    brick, and the structure after it under gravity."""
    model = model or StabilityModel()
    removed = {id(s.brick) for s in sites}
    by_id = {id(b): b for b in existing}
    stays = [b for b in existing if id(b) not in removed]
    # the structure before removal k is a prefix: what stays, then the removals reversed
    order = stays + [by_id.get(id(s.brick), s.brick) for s in reversed(sites)]
    if not sites:
        return []
    a = _Analysis([_body(b, model) for b in order], model)
    total = len(order)
    out = []
    for k, site in enumerate(sites):
        before = total - k
        out.append(a.step(before - 1, site.grasp_pair, before, before - 1))
    return out


def analyse_plan(
    rp: ResolvedPlan, model: StabilityModel | None = None, *, regrasp: bool = True
) -> list[StepStability]:
    """Every brick of ``rp`` in build order (``order: auto`` sorted as the compiler sorts):
    its step's stability, or (a brick the checks reject) why it cannot be placed.
    ``regrasp``: as the compiler does, a press that needs support on a brick whose grasp the
    plan leaves out is tried at its other knob pairs (``analyse_assembly``)."""
    from eif_exec.compiler import _removals, auto_order

    model = model or StabilityModel()
    if rp.mode == "assemble":
        bricks = auto_order(rp.bricks, top_down=False) if rp.order == "auto" else rp.bricks
        sites, failed = assembly_report(rp.board.studs, rp.existing, bricks)
        bad_existing = [b for b in rp.existing if id(b) in failed]
        if bad_existing:  # no structure to build on: every brick says why
            why = "the existing structure is rejected: " + "; ".join(
                f"{b.describe()}: {failed[id(b)]}" for b in bad_existing[:3]
            )
            return [_rejected(b, why) for b in bricks]
        held = _held_sites(rp.existing, sites, failed)
        steps = analyse_assembly(rp.existing, held, model, regrasp=regrasp)
        if rp.order == "auto" and not failed and any(r.needs_support for r in steps):
            better = safer_order(rp, [s.brick for s in held], model=model)
            if better is not None:  # as the compiler orders it
                bricks = better
                sites, failed = assembly_report(rp.board.studs, rp.existing, bricks)
                held = _held_sites(rp.existing, sites, failed)
                steps = analyse_assembly(rp.existing, held, model, regrasp=regrasp)
        rows = iter(steps)
        return [_rejected(b, failed[id(b)]) if id(b) in failed else next(rows) for b in bricks]
    try:
        removals = _removals(rp)
        if rp.order == "auto" or not rp.bricks:
            from eif_exec.compiler import auto_order as order

            removals = order(removals, top_down=True)
        sites = check_disassembly(rp.board.studs, rp.existing, removals)
    except PlanError as exc:
        return [_rejected_issue(str(i)) for i in exc.issues]
    return analyse_disassembly(rp.existing, sites, model)


def safer_order(
    rp: ResolvedPlan,
    bricks: Sequence[PlacedBrick],
    in_view: Callable[[int], bool] = lambda spacing: False,
    model: StabilityModel | None = None,
) -> list[PlacedBrick] | None:
    """An order of ``bricks`` (an assembly's build order, layer by layer) in which fewer
    presses need a hold, or None: each brick whose press needs one is moved, in turn, to
    the end of its layer (after the bricks of its layer that may tie down the one it presses
    on), kept where the checks still pass and fewer presses need a hold."""
    model = model or StabilityModel()

    def needing(order: Sequence[PlacedBrick]) -> list[PlacedBrick] | None:
        sites, failed = assembly_report(rp.board.studs, rp.existing, order, in_view)
        if failed:
            return None
        rows = analyse_assembly(rp.existing, sites, model, regrasp=True)
        if any(not r.stable for r in rows):
            return None
        return [s.brick for s, r in zip(sites, rows, strict=True) if r.needs_support]

    order = list(bricks)
    need = needing(order)
    if not need:
        return None
    best = len(need)
    changed = False
    for b in list(need)[:MAX_REORDERS]:
        i = next(j for j, o in enumerate(order) if o is b)
        end = i
        while end + 1 < len(order) and order[end + 1].layer == b.layer:
            end += 1
        if end == i:
            continue
        trial = order[:i] + order[i + 1 : end + 1] + [b] + order[end + 1 :]
        found = needing(trial)
        if found is not None and len(found) < best:
            order, best, changed = trial, len(found), True
            if not best:
                break
    return order if changed else None


MAX_REORDERS = 32
"""Presses that need a hold ``safer_order`` tries to avoid by moving (each costs an analysis
of the plan)."""


def _held_sites(
    existing: Sequence[PlacedBrick], sites: Sequence[Site], failed: dict[int, str]
) -> list[Site]:
    """The sites that rest on the plate or on bricks that can be placed: one that rests only
    on bricks that cannot is added to ``failed`` (nothing would hold it)."""
    occ: dict[tuple[int, int, int], PlacedBrick] = {}
    for b in existing:
        for c in b.cells:
            occ[(*c, b.layer)] = b
    out = []
    for site in sites:
        b = site.brick
        if b.layer > 1 and not any((*c, b.layer - 1) in occ for c in b.cells):
            failed[id(b)] = "rests only on bricks that cannot be placed"
            continue
        for c in b.cells:
            occ[(*c, b.layer)] = b
        out.append(site)
    return out


def _rejected(b: PlacedBrick, why: str) -> StepStability:
    return StepStability(b.id, False, False, None, error=why)


def _rejected_issue(message: str) -> StepStability:
    """A disassembly's problem: the brick its message names."""
    head = message.split(": ", 1)[-1]
    brick = head.split(" ", 2)[1] if head.startswith("brick ") else "?"
    return StepStability(brick, False, False, None, error=message)


def support_issues(
    rp: ResolvedPlan,
    sites: Sequence[Site],
    support_arm: bool,
    model: StabilityModel | None = None,
) -> tuple[list[SourceIssue], list[StepStability]]:
    """The problems of ``rp``'s checked ``sites`` under gravity and the press: a step after
    which the structure does not stand, and (without a support arm) a press that needs a
    hold below; with each step's analysis."""
    model = model or StabilityModel()
    if rp.mode == "assemble":
        rows = analyse_assembly(rp.existing, sites, model, regrasp=True)
    else:
        rows = analyse_disassembly(rp.existing, sites, model)
    issues: list[SourceIssue] = []
    for site, r in zip(sites, rows, strict=True):
        b = site.brick
        if not r.stable:
            load = (
                "no"
                if r.gravity_load is None or not math.isfinite(r.gravity_load)
                else (f"{r.gravity_load * 100:.0f} % of")
            )
            issues.append(SourceIssue(b.pos, f"{b.describe()}: the structure does not stand "
                                      f"under its own weight after this step ({load} its stud "
                                      "capacity would hold it)"))  # fmt: skip
        elif r.needs_support and not support_arm:
            issues.append(SourceIssue(b.pos, f"{b.describe()}: {support_reason(r, b, model)}"))
        elif r.needs_support and (r.hold is None or r.held_load is None or r.held_load > 1):
            why = (
                "no brick under it has a stud with room below for the support arm's pusher"
                if r.hold is None
                else f"even held under stud {r.hold[0]},{r.hold[1]} of layer {r.hold[2]} its "
                f"studs take {_share(r.held_load) or 0:.0%} of their capacity"
            )
            issues.append(SourceIssue(b.pos, f"{b.describe()}: its press needs support, and "
                                      f"{why}: it needs another grasp or order"))  # fmt: skip
    return issues, rows


def support_reason(r: StepStability, b: PlacedBrick, model: StabilityModel) -> str:
    """Why a press needs a support, in words: the load, the joint and where to hold."""
    assert r.max_load is not None
    force = press_force_n(b.type, model)
    joint = f" on the joint {r.joint[0]} on {r.joint[1]}" if r.joint else ""
    stud = f" at stud {r.stud[0]},{r.stud[1]}" if r.stud else ""
    hold = f" holding under stud {r.hold[0]},{r.hold[1]} of layer {r.hold[2]}" if r.hold else ""
    return (
        f"its {force:g} N press loads the studs{joint}{stud} to {r.max_load * 100:.0f} % of "
        f"their {model.capacity_text} capacity: it needs support, a second arm{hold}, "
        "and this cell has no support arm (support_arm in its cell config; --support-arm "
        "for a cell that has one; eif-exec stability PLAN shows every step); or another "
        "grasp or order"
    )


def format_stability(rows: Sequence[StepStability], model: StabilityModel) -> str:
    """The steps as a table a person reads, with a summary line."""
    head = (
        f"{len(rows)} steps; stud capacity {model.capacity_text}, press "
        f"{model.press_force_n:g} N (a 1x1: {model.press_force_single_n:g} N)"
    )
    table: list[tuple[str, ...]] = [("#", "brick", "stable", "support", "max load", "joint", "")]
    for i, r in enumerate(rows, 1):
        if r.error is not None:
            table.append((str(i), r.brick, "-", "-", "-", "-", f"cannot be placed: {r.error}"))
            continue
        joint = f"{r.joint[0]} on {r.joint[1]}" if r.joint else ""
        note = f"hold under stud {r.hold[0]},{r.hold[1]} layer {r.hold[2]}" if r.hold else ""
        table.append(
            (
                str(i), r.brick, "yes" if r.stable else "NO", "NEEDS" if r.needs_support else "",
                "-" if r.max_load is None else f"{r.max_load * 100:.0f} %", joint, note,
            )
        )  # fmt: skip
    widths = [max(len(row[c]) for row in table) for c in range(len(table[0]))]
    lines = [head, ""]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)).rstrip()
              for row in table]  # fmt: skip
    support = [r.brick for r in rows if r.needs_support]
    unstable = [r.brick for r in rows if r.error is None and not r.stable]
    rejected = [r.brick for r in rows if r.error is not None]
    lines += [
        "",
        f"{len(support)} presses need support"
        + (f" ({', '.join(support[:8])}{' ...' if len(support) > 8 else ''})" if support else "")
        + f", {len(unstable)} steps unstable, {len(rejected)} bricks cannot be placed",
    ]
    return "\n".join(lines) + "\n"


def press_load(
    bricks: Sequence[PlacedBrick],
    pressed: int,
    at: tuple[float, float],
    force_n: float,
    model: StabilityModel | None = None,
    holds: Sequence[tuple[int, float, float]] = (),
) -> tuple[float, tuple[str, str] | None]:
    """The highest stud load of the structure ``bricks`` (on the plate; any order) as a share
    of the capacity, under gravity and a press of ``force_n`` at ``at`` (board studs) on
    ``bricks[pressed]``; and the connection that limits it (upper id, lower id or
    ``plate``), None when no clutch force is needed. ``holds``: a pusher under each (brick
    index, x, y in board studs), pushing up on its underside. What the simulated cell's
    contact model breaks joints by."""
    model = model or StabilityModel()
    a = _Analysis([_body(b, model) for b in bricks], model)
    n = len(bricks)
    if a._straight_down(pressed, *at) and all(a._straight_down(i, *a._centre(i)) for i in range(n)):
        return 0.0, None
    a.programs += 1
    sol = _solve(a.s, n, (pressed, at[0], at[1], force_n / model.unit_n), holds)
    if sol.critical is None:
        return sol.t, None
    upper, lower, _ = a.s.clutch_joint[sol.critical]
    name = "plate" if lower < 0 else a.s.bodies[lower].brick.id
    return sol.t, (a.s.bodies[upper].brick.id, name)
