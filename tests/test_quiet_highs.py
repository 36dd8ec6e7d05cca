"""HiGHS stays quiet: no banner at construction, and the quiet object still solves."""

import subprocess
import sys

from ems_core.mpc.milp import quiet_highs

# HiGHS prints its banner once per process, at the first object it builds: each check
# therefore runs in a fresh interpreter.
_QUIET = "from ems_core.mpc.milp import quiet_highs; quiet_highs(); quiet_highs()"
_PLAIN = "import highspy; highspy.Highs()"


def _output(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return out.stdout + out.stderr


def test_quiet_highs_prints_nothing_where_a_plain_one_prints_its_banner():
    assert "HiGHS" not in _output(_QUIET)
    assert "Running HiGHS" in _output(_PLAIN)  # the control: what quiet_highs avoids is real


_PULP = ("from ems_core.mpc import milp; from test_mpc_milp import hand_problem; "
         "assert milp.solve_pulp(hand_problem(), 'pulp-highs').status == milp.OPTIMAL")


def test_pulps_highs_prints_no_banner_either():
    """The MPC's HiGHS back end goes through PuLP, whose own interface would print the banner."""
    from pathlib import Path

    code = f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); " + _PULP
    assert "HiGHS" not in _output(code)


def test_the_quiet_object_solves():
    h = quiet_highs()
    h.addVar(1.0, 3.0)
    h.changeColCost(0, 2.0)
    h.run()
    assert h.getInfo().objective_function_value == 2.0  # min 2x on [1, 3]: x = 1, exactly


def test_pulps_highs_still_solves_after_a_quiet_solve():
    """HiGHS fixes its thread count at the first solve of the process: a quiet object that
    ran first with another count made every later PuLP HiGHS solve fail (status not set)."""
    from ems_core.mpc import milp

    h = quiet_highs()
    h.addVar(0.0, 1.0)
    h.run()
    from test_mpc_milp import hand_problem  # the hand-checked MILP

    assert milp.solve_pulp(hand_problem(), "pulp-highs").status == milp.OPTIMAL
