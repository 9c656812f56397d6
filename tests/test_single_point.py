"""The one-point fast path of ``DeltaRobot.inverse`` (compiled entry point, issue #14 item 3):
the same bits as the batched kernels, every refusal and message of the general path."""

import numpy as np
import pytest

import deltacomp as dc
from deltacomp import backends
from deltacomp.exceptions import DeltaCompError, UnreachableError

numba = pytest.importorskip("numba")


@pytest.fixture(scope="module")
def robot():
    return dc.DeltaRobot.paper_table2()


def _points(n=200, seed=3, spread=1.0):
    """Points around the benchmark's (10, -500, 20) mm; ``spread=1`` reaches the workspace's
    edge (some unreachable), smaller stays inside."""
    rng = np.random.default_rng(seed)
    return np.array([10.0, -500.0, 20.0]) + spread * np.column_stack(
        [rng.uniform(-150, 150, n), rng.uniform(-150, 150, n), rng.uniform(-150, 150, n)])


def test_one_point_gives_the_bits_of_the_batched_path(robot):
    P = _points()
    with dc.backend("numba"):
        batch, reach = robot.inverse(P, unreachable="mask")
        assert 50 < reach.sum() < len(P)  # both kinds of points
        for i, p in enumerate(P):
            robot.inverse(P[0])  # the entry point is filled after the first call
            if reach[i]:
                got = robot.inverse(p)
                assert got.tobytes() == batch[i].tobytes()
                assert got.shape == (3,) and got.dtype == np.float64
            else:
                with pytest.raises(UnreachableError):
                    robot.inverse(p)


def test_views_readonly_and_byte_swapped_points(robot):
    P = _points(4, spread=0.1)
    with dc.backend("numba"):
        want = robot.inverse(P)
        robot.inverse(P[0])
        strided = np.asfortranarray(P)[1]  # a (3,) view with stride 4 * 8 bytes
        assert strided.strides != (8,)
        assert robot.inverse(strided).tobytes() == want[1].tobytes()
        ro = P[2].copy()
        ro.flags.writeable = False
        assert robot.inverse(ro).tobytes() == want[2].tobytes()
        swapped = P[3].astype(">f8")  # not the native dtype: the general path
        assert robot.inverse(swapped).tobytes() == want[3].tobytes()


def test_results_are_fresh_arrays(robot):
    p = _points(1, spread=0.1)[0]
    with dc.backend("numba"):
        a = robot.inverse(p)
        b = robot.inverse(p)
        assert a is not b
        a[:] = 0.0
        assert not np.array_equal(robot.inverse(p), a)


def test_unreachable_point_named_as_by_the_general_path(robot):
    far = np.array([1e4, -500.0, 0.0])
    with dc.backend("numba"):
        robot.inverse(_points(1, spread=0.1)[0])
        with pytest.raises(UnreachableError) as fast:
            robot.inverse(far)
        with pytest.raises(UnreachableError) as general:
            robot.inverse(far[None])
    assert "chain" in str(fast.value)
    assert str(fast.value).split("first:")[1].strip().split("|")[0].split(":", 1)[1] == \
        str(general.value).split("first:")[1].strip().split("|")[0].split(":", 1)[1]
    nanp = np.array([np.nan, -500.0, 0.0])
    with dc.backend("numba"), pytest.raises(UnreachableError):
        robot.inverse(nanp)


def test_bad_points_still_refused(robot):
    with dc.backend("numba"):
        robot.inverse(_points(1, spread=0.1)[0])
        for bad in (np.array([1 + 1j, 2, 3]), np.array(["a", "b", "c"]), np.zeros(4),
                    np.zeros((1, 2))):
            with pytest.raises(DeltaCompError):
                robot.inverse(bad)


def test_the_numpy_backend_is_not_bypassed(robot, monkeypatch):
    p = _points(1, spread=0.1)[0]
    with dc.backend("numba"):
        robot.inverse(p)
    called = []
    real = dc.kinematics._reference_solve_inverse
    monkeypatch.setattr(dc.kinematics, "_reference_solve_inverse",
                        lambda *a, **k: called.append(1) or real(*a, **k))
    with dc.backend("numpy"):
        theta = robot.inverse(p)
    assert called
    with dc.backend("numba"):
        np.testing.assert_allclose(theta, robot.inverse(p), rtol=0, atol=1e-12)


def test_set_default_forgets_the_cached_entries():
    robot = dc.DeltaRobot.paper()
    robot.inverse(np.array([0.0, -500.0, 0.0]))
    old = backends._default[:]
    try:
        backends.set_default("numpy")
        assert None not in backends.POINT_INVERSE
    finally:
        backends.set_default(old[0] if old else None)


def test_a_float64_point_takes_the_entry_point(robot, monkeypatch):
    p = _points(1, spread=0.1)[0]
    with dc.backend("numba"):
        want = robot.inverse(p)  # fills the entry point
        monkeypatch.setattr(dc.kinematics, "robot_inverse",
                            lambda *a: pytest.fail("general path taken"))
        assert robot.inverse(p).tobytes() == want.tobytes()
        assert robot.inverse(np.array(p.tolist())).tobytes() == want.tobytes()


@pytest.mark.parametrize("n", [0, 1, 2, 4, 6])
def test_a_one_dimensional_array_of_another_length_is_refused_by_the_fast_path(robot, n):
    p = _points(1, spread=0.1)[0]
    with dc.backend("numba"):
        robot.inverse(p)  # fills the entry point: the calls below go through it
        bad = np.resize(p, n)
        with pytest.raises(dc.ShapeError, match=rf"got \({n},\)"):
            robot.inverse(bad)
        assert bad.tolist() == np.resize(p, n).tolist()  # the input is never written


@pytest.mark.parametrize("how", ["pickle", "copy", "deepcopy"])
def test_pickled_and_copied_robots_leave_the_cache_behind(robot, how):
    import copy
    import pickle

    p = _points(1, spread=0.1)[0]
    with dc.backend("numba"):
        want = robot.inverse(p)
        robot.inverse(p)  # the entry point and the table's address are cached on the robot
        assert "_kernel_table_address" in robot.__dict__
        other = {"pickle": lambda r: pickle.loads(pickle.dumps(r)), "copy": copy.copy,
                 "deepcopy": copy.deepcopy}[how](robot)
        # only the fields travel: an address is valid in its own process and for its own table
        assert not any(k.startswith("_") for k in other.__dict__)
        assert other == robot
        assert other.inverse(p).tobytes() == want.tobytes()
        assert other._kernel_table_address == other._kernel_table.ctypes.data


def test_a_huge_one_dimensional_array_is_refused_without_a_copy(robot):
    p = _points(1, spread=0.1)[0]
    with dc.backend("numba"):
        robot.inverse(p)
        huge = np.broadcast_to(np.zeros(1), (10**11,))  # 800 GB if it were copied
        with pytest.raises(dc.ShapeError, match=r"got \(100000000000,\)"):
            robot.inverse(huge)


def test_long_double_points_take_the_general_path(robot):
    p = _points(1, spread=0.1)[0]
    with dc.backend("numba"):
        want = robot.inverse(p)
        np.testing.assert_array_equal(robot.inverse(p.astype(np.longdouble)), want)


class Tagged(dc.DeltaRobot):
    """A subclass with state of its own (module level: pickle finds it by name)."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        object.__setattr__(self, "tag", "cell 4")


def test_a_subclass_keeps_its_own_state_through_pickle_and_copy():
    import copy
    import pickle

    r = Tagged()
    p = np.array([10.0, -500.0, 20.0])
    r.inverse(p)
    want = r.inverse(p)
    for other in (pickle.loads(pickle.dumps(r)), copy.copy(r), copy.deepcopy(r)):
        assert other.tag == "cell 4" and type(other) is Tagged
        assert not any(k.startswith("_") for k in other.__dict__)  # the caches stay behind
        assert other.inverse(p).tobytes() == want.tobytes()


def test_threads_making_the_first_call_together_cache_one_table():
    import threading

    p = np.array([10.0, -500.0, 20.0])
    for trial in range(20):
        r = dc.DeltaRobot.paper_table2().with_errors(da=(0.01 * trial, 0.0, 0.0))
        start = threading.Barrier(4)
        results = []

        def call():
            start.wait()
            results.append(r.inverse(p))

        threads = [threading.Thread(target=call) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert r._kernel_table_address == r._kernel_table.ctypes.data
        assert all(x.tobytes() == results[0].tobytes() for x in results)
