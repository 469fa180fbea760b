"""The reachability yardstick on hand-drawn maps: a disc's spot, the cells clear of it, and whether a goal
is reachable around it."""
import numpy as np

from jaxnav.maps.grid import components
from jaxnav.studies import reachable


def test_a_spot_is_the_allowed_component_a_disc_starts_in():
    allowed = np.zeros((6, 9), bool)
    allowed[1:3, 1:3] = True  # two components of cells a disc centre may take
    allowed[4, 6:8] = True
    labels = components(~allowed)
    got = reachable.spots(labels, np.array([[4.5, 6.2]]))
    assert got.sum() == 2 and got[4, 6] and got[4, 7] and not got[1:3, 1:3].any()
    assert reachable.spots(labels, np.array([[0.5, 0.5]])).sum() == 0  # a centre on no allowed cell holds none


def test_cells_clear_of_a_spot_keep_the_reach_from_every_point_of_it():
    spot = np.zeros((11, 11), bool)
    spot[5, 5] = True
    clear = reachable.clear_of(spot, 1.5)
    assert not clear[5, 7] and clear[5, 8]  # squares 1 and 2 cells apart along a row
    assert not clear[7, 7] and clear[7, 8]  # sqrt(2) <= 1.5 < sqrt(5)
    assert reachable.clear_of(np.zeros((3, 3), bool), 1.5).all()


def test_a_goal_behind_a_penned_disc_is_not_reachable_and_one_around_it_is():
    free = np.ones((5, 20), bool)
    free[:, 0] = free[:, -1] = False
    spot = np.zeros_like(free)
    spot[2, 10] = True  # a disc held in the middle of a 5-row passage
    around = free & reachable.clear_of(spot, 1.5)
    assert not reachable.reachable(around, np.array([2.5, 2.5]), np.array([2.5, 17.5]))
    assert reachable.reachable(free, np.array([2.5, 2.5]), np.array([2.5, 17.5]))
    assert reachable.reachable(around, np.array([2.5, 2.5]), np.array([0.5, 5.5]))


def test_bad_input_is_one_line_and_exit_code_2(capsys, tmp_path):
    for args, needle in [(["--discs", "8,x"], "--discs"), (["--maps", "nowhere.png"], "--maps"),
                         (["--episodes", "0"], "--episodes"), ([], str(tmp_path / "none"))]:
        assert reachable.main([str(tmp_path / "none"), *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and needle in err[0], (args, err)
