"""Write validation in the engine (:meth:`runtime.loop.tags.TagTable.validate`), in process.

Every expected status below is written from the rules in the docstring of :mod:`runtime.loop.tags`
and the setup just below (controller_sim_a.yaml with the OUT limits moved off the MV range so the
two bounds of OUT_HI_LIM / OUT_LO_LIM are distinguishable), never computed by the code under test:

- an unknown id is BadNodeIdUnknown, a read-only tag BadNotWritable;
- a value of the wrong kind is BadTypeMismatch (a bool is not a number, a float is not an int, an
  int is not a bool; an int is a number, so a real tag takes it);
- NaN, ±inf or outside the tag's closed limits is BadOutOfRange; the limits are other parameters,
  the engineer's range (``runtime/loop/limits.py``; at start, the configured limits) or the
  engineering range: SP in [SP_LO_LIM, SP_HI_LIM], SP_HI_LIM in [SP_LO_LIM, min(SP_HI_ENG, PV EU
  high)], SP_LO_LIM in [max(SP_LO_ENG, PV EU low), SP_HI_LIM], OUT in [OUT_LO_LIM, OUT_HI_LIM],
  OUT_HI_LIM / OUT_LO_LIM likewise inside OUT_LO_ENG..OUT_HI_ENG and the MV range, SP_HI_ENG in
  [SP_LO_ENG, PV EU high], SP_LO_ENG in [PV EU low, SP_HI_ENG] (OUT's likewise, in the MV range), a
  rate maximum ≥ 0, an operator's rate ≥ 0 and, where the engineer's maximum is above 0, in
  (0, maximum] (0 = none only where the maximum is 0: here every maximum starts at 0),
  MODE_BLK/TARGET one of OOS, MAN, AUTO;
- OUT is BadInvalidState unless the loop is actually in MAN (before its first scan included).

Every cell is judged as an engineer (who may write every tag); the roles have their own tests.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from blocks import modes, status
from runtime.graph.executor import Command
from runtime.loop.tags import LOOP_TAGS

if TYPE_CHECKING:
    from conftest import Controller

Make = Callable[..., "Controller"]

# --- the setup the table is written against -------------------------------------------------------

PV_EU = (-5.0, 5.0)  # controller_sim_a.yaml: pv_range
MV_EU = (-20.0, 20.0)  # controller_sim_a.yaml: io.mv_range
SP_LO, SP_HI = -4.0, 4.0  # controller_sim_a.yaml: limits
OUT_LO, OUT_HI = -10.0, 15.0  # overridden here, inside the MV range
OVERRIDES = {"loops.0.limits.out_lo_lim": OUT_LO, "loops.0.limits.out_hi_lim": OUT_HI}

WRITABLE = [
    "SP", "OUT", "MODE_BLK/TARGET", "SP_HI_LIM", "SP_LO_LIM", "SP_RATE_UP", "SP_RATE_DN",
    "OUT_HI_LIM", "OUT_LO_LIM", "OUT_RATE_UP", "OUT_RATE_DN",
    "SP_HI_ENG", "SP_LO_ENG", "OUT_HI_ENG", "OUT_LO_ENG",
    "SP_RATE_UP_MAX", "SP_RATE_DN_MAX", "OUT_RATE_UP_MAX", "OUT_RATE_DN_MAX", "ADAPT_ENABLE",
]  # fmt: skip
OPERATOR = WRITABLE[:11]
ENGINEER = WRITABLE[11:]
REAL = [t for t in WRITABLE if t not in ("MODE_BLK/TARGET", "ADAPT_ENABLE")]

GOOD = status.GOOD
RANGE = status.BAD_OUT_OF_RANGE
TYPE = status.BAD_TYPE_MISMATCH
STATE = status.BAD_INVALID_STATE


def below(x: float) -> float:
    """The largest float below ``x``: just outside a lower edge."""
    return math.nextafter(x, -math.inf)


def above(x: float) -> float:
    """The smallest float above ``x``: just outside an upper edge."""
    return math.nextafter(x, math.inf)


# --- controllers in each state a write is judged in ------------------------------------------------


def _settled(make: Make, mode: str) -> Controller:
    """The controller after it has scanned into actual mode ``mode`` (or not at all: "unscanned")."""
    if mode == "unscanned":
        return make(**OVERRIDES)
    c = make(**OVERRIDES, **({"loops.0.mode": "MAN"} if mode == "MAN" else {}))
    if mode == "OOS":
        c.submit("mode_target", modes.OOS)
    c.run(2)  # the first scan is IMAN: the output path has no write result yet
    if mode == "IMAN":
        c.plant.link_up = False
        c.run(1)
    assert c.loop.signal("mode_actual") == modes.BY_NAME[mode], "the premise of the cells"
    return c


@pytest.fixture(scope="module")
def controllers(make_controller: Make) -> dict[str, Controller]:
    """One controller per state, shared: validate only reads (each test that writes builds its own)."""
    return {m: _settled(make_controller, m) for m in ("AUTO", "MAN", "OOS", "IMAN", "unscanned")}


def test_setup_is_what_the_table_assumes(controllers: dict[str, Controller]) -> None:
    """The limits and ranges the table is written against are the loaded configuration's."""
    c = controllers["AUTO"]
    loop = c.cfg.loops[0]
    assert (loop.pv_range, loop.io.mv_range) == (PV_EU, MV_EU)
    limits = ("sp_lo_lim", "sp_hi_lim", "out_lo_lim", "out_hi_lim")
    assert [c.loop.param(p) for p in limits] == [SP_LO, SP_HI, OUT_LO, OUT_HI]
    rates = ("sp_rate_up", "sp_rate_dn", "out_rate_up", "out_rate_dn")
    assert [c.loop.param(p) for p in rates] == [0.0] * len(rates)


def test_writable_tags_are_the_covered_ones() -> None:
    """The table covers exactly the writable tags: a new writable tag fails here until it has cells."""
    assert [t.name for t in LOOP_TAGS if t.sets is not None] == WRITABLE
    assert {t for t, *_ in CELLS} == set(WRITABLE)


# --- the boundary table ------------------------------------------------------------------------------

Cell = tuple[str, str, Any, int, str]
"""(tag, state, value, expected status, id); state ``"any"`` means each of AUTO and MAN."""

CELLS: list[Cell] = [
    # SP in [SP_LO_LIM, SP_HI_LIM] = [-4, 4]
    ("SP", "any", 1.5, GOOD, "inside"),
    ("SP", "any", 2, GOOD, "int-inside"),
    ("SP", "any", -4.0, GOOD, "at-SP_LO_LIM"),
    ("SP", "any", 4.0, GOOD, "at-SP_HI_LIM"),
    ("SP", "any", below(-4.0), RANGE, "just-below-SP_LO_LIM"),
    ("SP", "any", above(4.0), RANGE, "just-above-SP_HI_LIM"),
    ("SP", "any", 4.5, RANGE, "inside-EU-above-SP_HI_LIM"),
    ("SP", "any", -5, RANGE, "int-below"),
    # OUT in [OUT_LO_LIM, OUT_HI_LIM] = [-10, 15], in MAN only
    ("OUT", "MAN", 2.5, GOOD, "inside"),
    ("OUT", "MAN", 3, GOOD, "int-inside"),
    ("OUT", "MAN", -10.0, GOOD, "at-OUT_LO_LIM"),
    ("OUT", "MAN", 15.0, GOOD, "at-OUT_HI_LIM"),
    ("OUT", "MAN", below(-10.0), RANGE, "just-below-OUT_LO_LIM"),
    ("OUT", "MAN", above(15.0), RANGE, "just-above-OUT_HI_LIM"),
    ("OUT", "MAN", 18.0, RANGE, "inside-MV-range-above-OUT_HI_LIM"),
    ("OUT", "AUTO", 2.5, STATE, "inside-but-AUTO"),
    ("OUT", "AUTO", 15.0, STATE, "at-limit-but-AUTO"),
    ("OUT", "OOS", 2.5, STATE, "inside-but-OOS"),
    ("OUT", "IMAN", 2.5, STATE, "inside-but-IMAN"),
    ("OUT", "unscanned", 2.5, STATE, "inside-before-the-first-scan"),
    # MODE_BLK/TARGET one of OOS 128, MAN 16, AUTO 8
    ("MODE_BLK/TARGET", "any", modes.OOS, GOOD, "OOS"),
    ("MODE_BLK/TARGET", "any", modes.MAN, GOOD, "MAN"),
    ("MODE_BLK/TARGET", "any", modes.AUTO, GOOD, "AUTO"),
    ("MODE_BLK/TARGET", "any", modes.IMAN, RANGE, "IMAN-not-permitted"),
    ("MODE_BLK/TARGET", "any", modes.LO, RANGE, "LO-not-permitted"),
    ("MODE_BLK/TARGET", "any", modes.AUTO - 1, RANGE, "just-below-AUTO"),
    ("MODE_BLK/TARGET", "any", modes.AUTO + 1, RANGE, "just-above-AUTO"),
    ("MODE_BLK/TARGET", "any", modes.MAN - 1, RANGE, "just-below-MAN"),
    ("MODE_BLK/TARGET", "any", modes.MAN + 1, RANGE, "just-above-MAN"),
    ("MODE_BLK/TARGET", "any", modes.OOS - 1, RANGE, "just-below-OOS"),
    ("MODE_BLK/TARGET", "any", modes.OOS + 1, RANGE, "just-above-OOS"),
    ("MODE_BLK/TARGET", "any", modes.AUTO | modes.MAN, RANGE, "two-bits"),
    ("MODE_BLK/TARGET", "any", 0, RANGE, "no-bit"),
    ("MODE_BLK/TARGET", "any", -modes.AUTO, RANGE, "negative"),
    ("MODE_BLK/TARGET", "any", float(modes.AUTO), TYPE, "float-for-int"),
    ("MODE_BLK/TARGET", "any", True, TYPE, "bool-for-int"),
    ("MODE_BLK/TARGET", "any", "AUTO", TYPE, "str"),
    ("MODE_BLK/TARGET", "any", None, TYPE, "None"),
    ("MODE_BLK/TARGET", "any", math.nan, TYPE, "nan-is-a-float"),
    # SP_HI_LIM in [SP_LO_LIM, min(SP_HI_ENG, PV EU high)] = [-4, 4]
    ("SP_HI_LIM", "any", 3.5, GOOD, "inside"),
    ("SP_HI_LIM", "any", 3, GOOD, "int-inside"),
    ("SP_HI_LIM", "any", -4.0, GOOD, "at-SP_LO_LIM"),
    ("SP_HI_LIM", "any", 4.0, GOOD, "at-SP_HI_ENG"),
    ("SP_HI_LIM", "any", below(-4.0), RANGE, "just-below-SP_LO_LIM"),
    ("SP_HI_LIM", "any", above(4.0), RANGE, "just-above-SP_HI_ENG"),
    ("SP_HI_LIM", "any", 5.0, RANGE, "at-EU-high-above-SP_HI_ENG"),
    # SP_LO_LIM in [max(SP_LO_ENG, PV EU low), SP_HI_LIM] = [-4, 4]
    ("SP_LO_LIM", "any", -3.5, GOOD, "inside"),
    ("SP_LO_LIM", "any", -3, GOOD, "int-inside"),
    ("SP_LO_LIM", "any", -4.0, GOOD, "at-SP_LO_ENG"),
    ("SP_LO_LIM", "any", 4.0, GOOD, "at-SP_HI_LIM"),
    ("SP_LO_LIM", "any", below(-4.0), RANGE, "just-below-SP_LO_ENG"),
    ("SP_LO_LIM", "any", above(4.0), RANGE, "just-above-SP_HI_LIM"),
    ("SP_LO_LIM", "any", -5.0, RANGE, "at-EU-low-below-SP_LO_ENG"),
    # OUT_HI_LIM in [OUT_LO_LIM, min(OUT_HI_ENG, MV EU high)] = [-10, 15]
    ("OUT_HI_LIM", "any", 12.5, GOOD, "inside"),
    ("OUT_HI_LIM", "any", 12, GOOD, "int-inside"),
    ("OUT_HI_LIM", "any", -10.0, GOOD, "at-OUT_LO_LIM"),
    ("OUT_HI_LIM", "any", 15.0, GOOD, "at-OUT_HI_ENG"),
    ("OUT_HI_LIM", "any", below(-10.0), RANGE, "just-below-OUT_LO_LIM"),
    ("OUT_HI_LIM", "any", above(15.0), RANGE, "just-above-OUT_HI_ENG"),
    ("OUT_HI_LIM", "any", 18.0, RANGE, "inside-MV-range-above-OUT_HI_ENG"),
    # OUT_LO_LIM in [max(OUT_LO_ENG, MV EU low), OUT_HI_LIM] = [-10, 15]
    ("OUT_LO_LIM", "any", -8.0, GOOD, "inside"),
    ("OUT_LO_LIM", "any", -7, GOOD, "int-inside"),
    ("OUT_LO_LIM", "any", -10.0, GOOD, "at-OUT_LO_ENG"),
    ("OUT_LO_LIM", "any", 15.0, GOOD, "at-OUT_HI_LIM"),
    ("OUT_LO_LIM", "any", below(-10.0), RANGE, "just-below-OUT_LO_ENG"),
    ("OUT_LO_LIM", "any", above(15.0), RANGE, "just-above-OUT_HI_LIM"),
    ("OUT_LO_LIM", "any", -15.0, RANGE, "inside-MV-range-below-OUT_LO_ENG"),
    # the engineer's range: SP_HI_ENG in [SP_LO_ENG, PV EU high] = [-4, 5]; SP_LO_ENG in [-5, 4]
    ("SP_HI_ENG", "any", 4.5, GOOD, "inside-wider-than-now"),
    ("SP_HI_ENG", "any", 5.0, GOOD, "at-EU-high"),
    ("SP_HI_ENG", "any", -4.0, GOOD, "at-SP_LO_ENG"),
    ("SP_HI_ENG", "any", above(5.0), RANGE, "just-above-EU-high"),
    ("SP_HI_ENG", "any", below(-4.0), RANGE, "just-below-SP_LO_ENG"),
    ("SP_LO_ENG", "any", -4.5, GOOD, "inside-wider-than-now"),
    ("SP_LO_ENG", "any", -5.0, GOOD, "at-EU-low"),
    ("SP_LO_ENG", "any", 4.0, GOOD, "at-SP_HI_ENG"),
    ("SP_LO_ENG", "any", below(-5.0), RANGE, "just-below-EU-low"),
    ("SP_LO_ENG", "any", above(4.0), RANGE, "just-above-SP_HI_ENG"),
    # OUT_HI_ENG in [OUT_LO_ENG, MV EU high] = [-10, 20]; OUT_LO_ENG in [MV EU low, OUT_HI_ENG] = [-20, 15]
    ("OUT_HI_ENG", "any", 18.0, GOOD, "inside-wider-than-now"),
    ("OUT_HI_ENG", "any", 20.0, GOOD, "at-EU-high"),
    ("OUT_HI_ENG", "any", -10.0, GOOD, "at-OUT_LO_ENG"),
    ("OUT_HI_ENG", "any", above(20.0), RANGE, "just-above-EU-high"),
    ("OUT_HI_ENG", "any", below(-10.0), RANGE, "just-below-OUT_LO_ENG"),
    ("OUT_LO_ENG", "any", -15.0, GOOD, "inside-wider-than-now"),
    ("OUT_LO_ENG", "any", -20.0, GOOD, "at-EU-low"),
    ("OUT_LO_ENG", "any", 15.0, GOOD, "at-OUT_HI_ENG"),
    ("OUT_LO_ENG", "any", below(-20.0), RANGE, "just-below-EU-low"),
    ("OUT_LO_ENG", "any", above(15.0), RANGE, "just-above-OUT_HI_ENG"),
    # ADAPT_ENABLE a bool
    ("ADAPT_ENABLE", "any", True, GOOD, "True"),
    ("ADAPT_ENABLE", "any", False, GOOD, "False"),
    ("ADAPT_ENABLE", "any", 1, TYPE, "int-for-bool"),
    ("ADAPT_ENABLE", "any", 0, TYPE, "zero-for-bool"),
    ("ADAPT_ENABLE", "any", 1.0, TYPE, "float-for-bool"),
    ("ADAPT_ENABLE", "any", "true", TYPE, "str"),
    ("ADAPT_ENABLE", "any", None, TYPE, "None"),
    ("ADAPT_ENABLE", "any", math.nan, TYPE, "nan"),
    # the rates and their maxima, each finite and >= 0; every maximum is 0 here (no upper limit)
    *(
        cell
        for rate in ("SP_RATE_UP", "SP_RATE_DN", "OUT_RATE_UP", "OUT_RATE_DN", *ENGINEER[4:8])
        for cell in (
            (rate, "any", 0.5, GOOD, "inside"),
            (rate, "any", 2, GOOD, "int-inside"),
            (rate, "any", 0.0, GOOD, "at-zero-none"),
            (rate, "any", -0.0, GOOD, "at-minus-zero"),
            (rate, "any", 1e300, GOOD, "huge-no-upper-limit"),
            (rate, "any", below(0.0), RANGE, "just-below-zero"),
            (rate, "any", -1, RANGE, "int-below-zero"),
        )
    ),
    # what is not a number, on every real tag (OUT judged in MAN, where its value decides)
    *(
        (tag, "MAN" if tag == "OUT" else "any", value, expected, name)
        for tag in REAL
        for value, expected, name in (
            (math.nan, RANGE, "nan"),
            (math.inf, RANGE, "+inf"),
            (-math.inf, RANGE, "-inf"),
            ("1.0", TYPE, "str"),
            (True, TYPE, "bool-for-real"),
            (False, TYPE, "False-for-real"),
            (None, TYPE, "None"),
            ([1.0], TYPE, "list"),
        )
    ),
]


def _expand(cells: list[Cell]) -> Iterator[Any]:
    for tag, state, value, expected, name in cells:
        for s in ("AUTO", "MAN") if state == "any" else (state,):
            yield pytest.param(tag, s, value, expected, id=f"{tag}-{name}-{s}")


@pytest.mark.parametrize(("tag", "state", "value", "expected"), list(_expand(CELLS)))
def test_boundary_table(
    controllers: dict[str, Controller], tag: str, state: str, value: Any, expected: int
) -> None:
    """Each cell: the documented status; commands only when Good; validating changes nothing."""
    c = controllers[state]
    before = c.parameters()
    code, commands = c.table.validate(c.tag_id(tag), value)
    assert status.name(code) == status.name(expected)
    assert bool(commands) == (expected == GOOD)
    assert c.changed_since(before) == {}


@pytest.mark.parametrize(
    "tag",
    [t.name for t in LOOP_TAGS if t.sets is None],
)
def test_read_only_tags_are_not_writable(controllers: dict[str, Controller], tag: str) -> None:
    """Every loop tag without a parameter behind it: BadNotWritable, whatever the value."""
    c = controllers["MAN"]
    for value in (0.0, 1, True, "x", None):
        assert c.table.validate(c.tag_id(tag), value) == (status.BAD_NOT_WRITABLE, [])


def test_diagnostics_are_not_writable(controllers: dict[str, Controller]) -> None:
    """The Diagnostics tags are read-only too."""
    c = controllers["AUTO"]
    diag = [t.info.id for t in c.table.tags if t.info.path.startswith("Diagnostics/")]
    assert diag, "the table has Diagnostics tags"
    for tag_id in diag:
        assert c.table.validate(tag_id, 0) == (status.BAD_NOT_WRITABLE, [])


@pytest.mark.parametrize("where", ["minus-one", "len", "len-plus-one", "huge"])
def test_unknown_ids(controllers: dict[str, Controller], where: str) -> None:
    """An id outside [0, len(tags)): BadNodeIdUnknown, never an index from the end."""
    c = controllers["MAN"]
    n = len(c.table.tags)
    tag_id = {"minus-one": -1, "len": n, "len-plus-one": n + 1, "huge": 2**63}[where]
    assert c.table.validate(tag_id, 1.0) == (status.BAD_NODE_ID_UNKNOWN, [])


def test_limits_are_the_current_parameters(make_controller: Make) -> None:
    """SP's limit is SP_HI_LIM as the next scan will take it: a lowered limit refuses what it
    admitted as soon as it is accepted, before the scan that applies it, and after."""
    c = _settled(make_controller, "AUTO")
    sp, hi = c.tag_id("SP"), c.tag_id("SP_HI_LIM")
    assert c.table.validate(sp, 3.0)[0] == GOOD
    code, commands = c.table.validate(hi, 2.0)
    assert code == GOOD
    for cmd in commands:
        c.ex.submit(cmd)
    assert c.loop.param("sp_hi_lim") == SP_HI  # not applied before the next scan ...
    assert c.table.validate(sp, 3.0)[0] == RANGE  # ... but what the next write is judged with
    c.run(1)
    assert c.table.validate(sp, 3.0)[0] == RANGE
    assert c.table.validate(sp, 2.0)[0] == GOOD
    assert c.table.validate(c.tag_id("SP_LO_LIM"), above(2.0))[0] == RANGE


# --- writes between the same two scans (found by tests/test_validation_fuzz.py) -----------------------


def _accept(c: Controller, tag: str, value: Any, role: str = "operator") -> int:
    code, effects = c.table.validate(c.tag_id(tag), value, role)  # type: ignore[arg-type]
    c.table.accept(effects, c.ex.submit)
    return code


def test_limits_written_between_two_scans_cannot_cross(make_controller: Make) -> None:
    """SP_HI_LIM = 0 then SP_LO_LIM = 1 before the next scan: the second is refused (both were
    Good, judged against the last scan's SP_HI_LIM of 4, and the scan left SP_LO_LIM above
    SP_HI_LIM); OUT's limits likewise."""
    c = _settled(make_controller, "AUTO")
    assert _accept(c, "SP_HI_LIM", 0.0) == GOOD
    assert _accept(c, "SP_LO_LIM", 1.0) == RANGE
    assert _accept(c, "SP", 0.5) == RANGE
    assert _accept(c, "OUT_HI_LIM", -5.0) == GOOD
    assert _accept(c, "OUT_LO_LIM", 5.0) == RANGE
    c.run(1)
    assert [c.loop.param(p) for p in ("sp_lo_lim", "sp_hi_lim", "out_lo_lim", "out_hi_lim")] == [
        SP_LO, 0.0, OUT_LO, -5.0,
    ]  # fmt: skip


def test_a_narrowed_range_pulls_a_limit_accepted_since_the_last_scan(make_controller: Make) -> None:
    """SP_HI_LIM 2.5 in effect, 3.8 accepted, then SP_HI_ENG narrowed to 3: the scan leaves
    SP_HI_LIM on the new fence (3), not at 3.8 outside it (the pull looked at 2.5)."""
    c = _settled(make_controller, "AUTO")
    assert _accept(c, "SP_HI_LIM", 2.5) == GOOD
    c.run(1)
    assert _accept(c, "SP_HI_LIM", 3.8) == GOOD
    assert _accept(c, "SP_HI_ENG", 3.0, "engineer") == GOOD
    c.run(1)
    assert (c.loop.param("sp_hi_lim"), c.table.hard["FIC101"].sp_hi_eng) == (3.0, 3.0)


def test_a_rate_maximum_keeps_a_rate_accepted_since_the_last_scan(make_controller: Make) -> None:
    """SP_RATE_UP 1 accepted, then SP_RATE_UP_MAX 2: 1 lies in (0, 2] and stays (the pull took the
    last scan's 0, "none", and overwrote the operator's accepted 1 with 2)."""
    c = _settled(make_controller, "AUTO")
    assert _accept(c, "SP_RATE_UP", 1.0) == GOOD
    assert _accept(c, "SP_RATE_UP_MAX", 2.0, "engineer") == GOOD
    c.run(1)
    assert c.loop.param("sp_rate_up") == 1.0


# --- what an accepted write sets, and what a refused one does not ------------------------------------

L = "FIC101_"
APPLIES: list[tuple[str, Any, dict[tuple[str, str], Any]]] = [
    ("SP", 2.5, {(L + "spl", "sp_target"): 2.5}),
    ("SP", 2, {(L + "spl", "sp_target"): 2.0}),  # an int written to a real is set as a float
    ("OUT", 3.0, {(L + "awo", "out_man"): 3.0}),
    ("MODE_BLK/TARGET", modes.OOS, {(L + "dmc", "mode_target"): modes.OOS}),
    ("SP_HI_LIM", 3.0, {(L + "spl", "sp_hi_lim"): 3.0}),
    ("SP_LO_LIM", -3.0, {(L + "spl", "sp_lo_lim"): -3.0}),
    ("SP_RATE_UP", 0.5, {(L + "spl", "sp_rate_up"): 0.5}),
    ("SP_RATE_DN", 0.25, {(L + "spl", "sp_rate_dn"): 0.25}),
    (
        "OUT_HI_LIM",
        12.0,
        {(L + "awo", "out_hi_lim"): 12.0, (L + "ao", "hi"): 12.0, (L + "weights", "out_hi_lim"): 12.0},
    ),
    (
        "OUT_LO_LIM",
        -8.0,
        {(L + "awo", "out_lo_lim"): -8.0, (L + "ao", "lo"): -8.0, (L + "weights", "out_lo_lim"): -8.0},
    ),
    (
        "OUT_RATE_UP",
        0.5,
        {(L + "awo", "out_rate_up"): 0.5, (L + "ao", "rate_up"): 0.5, (L + "weights", "out_rate_up"): 0.5},
    ),
    (
        "OUT_RATE_DN",
        0.25,
        {(L + "awo", "out_rate_dn"): 0.25, (L + "ao", "rate_dn"): 0.25, (L + "weights", "out_rate_dn"): 0.25},
    ),
    ("ADAPT_ENABLE", False, {(L + "weights", "adapt_enable"): False}),
    # an engineer's limit is no block input: widening the range moves nothing ...
    ("SP_HI_ENG", 4.5, {}),
    ("SP_LO_ENG", -4.5, {}),
    ("OUT_HI_ENG", 18.0, {}),
    ("OUT_LO_ENG", -15.0, {}),
    # ... and a rate maximum above 0 pulls the operator's rate of 0 (none) up to it
    ("SP_RATE_UP_MAX", 1.0, {(L + "spl", "sp_rate_up"): 1.0}),
    ("SP_RATE_DN_MAX", 1.0, {(L + "spl", "sp_rate_dn"): 1.0}),
    (
        "OUT_RATE_UP_MAX",
        1.0,
        {(L + "awo", "out_rate_up"): 1.0, (L + "ao", "rate_up"): 1.0, (L + "weights", "out_rate_up"): 1.0},
    ),
    (
        "OUT_RATE_DN_MAX",
        1.0,
        {(L + "awo", "out_rate_dn"): 1.0, (L + "ao", "rate_dn"): 1.0, (L + "weights", "out_rate_dn"): 1.0},
    ),
]


def test_every_writable_tag_has_an_apply_case() -> None:
    assert {t for t, _, _ in APPLIES} == set(WRITABLE)


@pytest.mark.parametrize(
    ("tag", "value", "expected"), [pytest.param(*a, id=f"{a[0]}={a[1]!r}") for a in APPLIES]
)
def test_accepted_write_sets_exactly_its_parameters(
    make_controller: Make, tag: str, value: Any, expected: dict[Any, Any]
) -> None:
    """Submitted, the commands change nothing until the next scan, then exactly the named inputs."""
    c = _settled(make_controller, "MAN")
    before = c.parameters()
    code, effects = c.table.validate(c.tag_id(tag), value)
    assert code == GOOD
    c.table.accept(effects, c.ex.submit)
    commands = [e for e in effects if isinstance(e, Command)]
    assert {(cmd.block, cmd.port): cmd.value for cmd in commands} == expected
    assert c.changed_since(before) == {}
    c.run(1)
    # A pulse input (OUT's operator value) is consumed by that scan and back at its default.
    inputs = c.ex.graph.inputs
    assert c.changed_since(before) == {k: v for k, v in expected.items() if not inputs[k[0]][k[1]].pulse}


def test_out_written_in_man_is_the_output(make_controller: Make) -> None:
    """OUT's parameter is a one-scan pulse: what shows the write is OUT itself, which is the written
    value once the weighting's answer has reached the DMC (a next-scan connection: two scans)."""
    c = _settled(make_controller, "MAN")
    held = c.loop.signal("out")
    code, commands = c.table.validate(c.tag_id("OUT"), 3.0)
    assert code == GOOD and held != 3.0
    for cmd in commands:
        c.ex.submit(cmd)
    c.run(2)
    assert c.loop.signal("out") == 3.0
    c.run(3)
    assert c.loop.signal("out") == 3.0  # held: a pulse, not a value forced every scan


@pytest.mark.parametrize("state", ["AUTO", "MAN", "OOS", "IMAN", "unscanned"])
def test_refused_writes_change_nothing(make_controller: Make, state: str) -> None:
    """Every refused cell of a state, on one controller: no commands, and after a scan its
    parameters are as they were."""
    c = _settled(make_controller, state)
    before = c.parameters()
    refused = [p.values for p in _expand(CELLS) if p.values[1] == state and p.values[3] != GOOD]
    assert refused, "the table has refused cells in this state"
    for tag, _, value, expected in refused:
        assert c.table.validate(c.tag_id(tag), value) == (expected, []), (tag, value)
    c.run(1)
    assert c.changed_since(before) == {}


# --- an int beyond the float range (found by this table: it raised OverflowError) --------------------


@pytest.mark.parametrize(
    ("tag", "value"),
    [
        pytest.param("SP", 10**400, id="SP-1e400"),
        pytest.param("OUT_HI_LIM", 10**400, id="OUT_HI_LIM-1e400"),
        pytest.param("SP_RATE_UP", -(10**400), id="SP_RATE_UP-minus-1e400"),
    ],
)
def test_int_beyond_float_range_is_out_of_range(
    controllers: dict[str, Controller], tag: str, value: int
) -> None:
    """An integer outside every limit is BadOutOfRange like any other number outside the limits."""
    c = controllers["MAN"]
    assert c.table.validate(c.tag_id(tag), value) == (RANGE, [])


# --- a property over any value ------------------------------------------------------------------------

LIMITS: dict[str, tuple[float, float]] = {
    "SP": (SP_LO, SP_HI),
    "OUT": (OUT_LO, OUT_HI),
    "SP_HI_LIM": (SP_LO, SP_HI),
    "SP_LO_LIM": (SP_LO, SP_HI),
    "OUT_HI_LIM": (OUT_LO, OUT_HI),
    "OUT_LO_LIM": (OUT_LO, OUT_HI),
    "SP_HI_ENG": (SP_LO, PV_EU[1]),
    "SP_LO_ENG": (PV_EU[0], SP_HI),
    "OUT_HI_ENG": (OUT_LO, MV_EU[1]),
    "OUT_LO_ENG": (MV_EU[0], OUT_HI),
    **dict.fromkeys(
        ("SP_RATE_UP", "SP_RATE_DN", "OUT_RATE_UP", "OUT_RATE_DN", *ENGINEER[4:8]), (0.0, math.inf)
    ),
}
"""The closed range of each real tag's Good values, in the setup above."""

LINK_INT = st.integers(-(2**63), 2**64 - 1)
"""The integers a link message can carry (MessagePack: int64 and uint64)."""

ANY_VALUE = st.one_of(
    st.floats(),  # NaN and ±inf included
    st.floats(-30.0, 30.0),  # where the limits are
    LINK_INT,
    st.integers(-200, 200),
    st.booleans(),
    st.text(max_size=8),
    st.none(),
    st.binary(max_size=4),
    st.lists(st.floats(), max_size=2),
    st.sampled_from([modes.OOS, modes.MAN, modes.AUTO, modes.IMAN, modes.LO]),
)


@settings(max_examples=600, deadline=None)
@given(tag=st.sampled_from(WRITABLE), state=st.sampled_from(["AUTO", "MAN"]), value=ANY_VALUE)
def test_validate_answers_any_value(
    controllers: dict[str, Controller], tag: str, state: str, value: Any
) -> None:
    """Never raises; a known status; commands iff Good; a Good value is of the tag's kind and in range."""
    c = controllers[state]
    code, commands = c.table.validate(c.tag_id(tag), value)
    assert code in status.NAMES
    assert bool(commands) == (code == GOOD)
    if code != GOOD:
        return
    if tag == "MODE_BLK/TARGET":
        assert type(value) is int and value in (modes.OOS, modes.MAN, modes.AUTO)
    elif tag == "ADAPT_ENABLE":
        assert type(value) is bool
    else:
        assert type(value) in (int, float) and math.isfinite(value)
        lo, hi = LIMITS[tag]
        assert lo <= value <= hi
        assert tag != "OUT" or state == "MAN"


# --- the engineer's range: narrowing it pulls the operator's limits inside; roles ----------------------


@pytest.mark.parametrize(
    ("tag", "value", "pulled"),
    [
        pytest.param("SP_HI_ENG", 2.0, {(L + "spl", "sp_hi_lim"): 2.0}, id="hi-below-the-operator-hi"),
        pytest.param("SP_HI_ENG", -4.0, {(L + "spl", "sp_hi_lim"): -4.0}, id="hi-at-the-operator-lo"),
        pytest.param("SP_LO_ENG", 1.0, {(L + "spl", "sp_lo_lim"): 1.0}, id="lo-above-the-operator-lo"),
        pytest.param(
            "OUT_HI_ENG",
            5.0,
            {(L + "awo", "out_hi_lim"): 5.0, (L + "ao", "hi"): 5.0, (L + "weights", "out_hi_lim"): 5.0},
            id="out-hi-below-the-operator-hi",
        ),
    ],
)
def test_narrowing_the_engineers_range_pulls_the_operators_limits(
    make_controller: Make, tag: str, value: float, pulled: dict[tuple[str, str], float]
) -> None:
    """The fence holds at once; the operator's limits outside it are pulled onto it at the next
    scan; an operator's later write outside it is refused."""
    c = _settled(make_controller, "AUTO")
    before = c.parameters()
    code, effects = c.table.validate(c.tag_id(tag), value)
    assert code == GOOD
    c.table.accept(effects, c.ex.submit)
    assert c.table.hard["FIC101"].get(tag.lower()) == value
    c.run(1)
    assert c.changed_since(before) == pulled
    operator_tag = tag.replace("_ENG", "_LIM")
    outside = above(value) if "_HI_" in tag else below(value)
    assert c.table.validate(c.tag_id(operator_tag), outside, "operator")[0] == RANGE


def test_a_rate_under_a_maximum_cannot_be_none_or_above_it(make_controller: Make) -> None:
    """With SP_RATE_UP_MAX = 1: an operator's SP_RATE_UP of 0 (none) or above 1 is refused; (0, 1] is not."""
    c = _settled(make_controller, "AUTO")
    code, effects = c.table.validate(c.tag_id("SP_RATE_UP_MAX"), 1.0)
    assert code == GOOD
    c.table.accept(effects, c.ex.submit)
    rate = c.tag_id("SP_RATE_UP")
    assert [c.table.validate(rate, v, "operator")[0] for v in (0.0, 0.5, 1.0, above(1.0))] == [
        RANGE, GOOD, GOOD, RANGE,
    ]  # fmt: skip


ROLE = status.BAD_USER_ACCESS_DENIED


@pytest.mark.parametrize("tag", WRITABLE)
@pytest.mark.parametrize("role", ["viewer", "operator", "engineer"])
def test_each_tag_is_written_by_its_role_and_up(
    controllers: dict[str, Controller], tag: str, role: str
) -> None:
    """Operators write SP, the mode, OUT and their limits and rates; engineers all of that plus the
    engineer's range, the rate maxima and ADAPT_ENABLE; viewers nothing. A refused role queues nothing."""
    c = controllers["MAN"]
    needed = "operator" if tag in OPERATOR else "engineer"
    value = {"MODE_BLK/TARGET": modes.MAN, "ADAPT_ENABLE": True}.get(tag, 0.0)
    code, effects = c.table.validate(c.tag_id(tag), value, role)  # type: ignore[arg-type]
    allowed = role == "engineer" or (role == "operator" and needed == "operator")
    assert (code != ROLE) is allowed
    if not allowed:
        assert effects == []
