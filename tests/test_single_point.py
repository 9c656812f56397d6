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
        pin = other.__dict__["_kernel_table_pin"]  # the read-only copy the address points into
        assert other._kernel_table_address == pin.table.ctypes.data
        assert pin.table.tobytes() == other._kernel_table.tobytes()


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
            with dc.backend("numba"):  # a thread starts with the default backend
                results.append(r.inverse(p))

        threads = [threading.Thread(target=call) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        pin = r.__dict__["_kernel_table_pin"]
        assert r._kernel_table_address == pin.table.ctypes.data
        assert pin.table.tobytes() == r._kernel_table.tobytes()
        assert all(x.tobytes() == results[0].tobytes() for x in results)


class TableOfAnother(dc.DeltaRobot):
    """A subclass that overrides the kernel table (module level, as a user's would be)."""

    @property
    def _kernel_table(self):
        return dc.DeltaRobot.paper_table2()._kernel_table


def test_the_fast_path_follows_an_overridden_kernel_table():
    r = TableOfAnother()
    p = np.array([10.0, -480.0, 5.0])
    with dc.backend("numba"):
        want = r.solve_inverse(p[None]).theta[0]
        for _ in range(3):  # the first call fills the entry point, the others take it
            assert r.inverse(p).tobytes() == want.tobytes()
        assert "_kernel_table_pin" in vars(r)


def test_a_robot_whose_chains_use_another_robot_does_not_deadlock():
    import threading

    ref = dc.DeltaRobot.paper()

    class Calibrated(dc.DeltaRobot):
        def chains(self, *, nominal=False):
            ref.inverse(np.array([0.0, -500.0, 0.0]))  # another robot's table, on first use
            return super().chains(nominal=nominal)

    p = np.array([10.0, -480.0, 5.0])
    got = []

    def calls():
        with dc.backend("numba"):  # (a thread starts with the default backend: be explicit)
            r = Calibrated()
            got.extend([r.inverse(p), r.inverse(p), r.solve_inverse(p[None]).theta[0]])

    t = threading.Thread(target=calls, daemon=True)
    t.start()
    t.join(60)
    assert not t.is_alive(), "inverse hung"
    assert got[0].tobytes() == got[1].tobytes() == got[2].tobytes()


def test_a_hand_copied_dict_reads_a_live_table():
    import copy
    import pickle

    p = np.array([10.0, -480.0, 5.0])
    with dc.backend("numba"):
        a = dc.DeltaRobot.paper_table2()
        a.inverse(p)
        a.inverse(p)
        assert "_kernel_table_pin" in vars(a)
        b = object.__new__(dc.DeltaRobot)
        b.__dict__.update(copy.deepcopy(vars(a)))  # the pin is shared: its table never changes
        del a
        assert b.inverse(p).tobytes() == b.solve_inverse(p[None]).theta[0].tobytes()
    with pytest.raises(TypeError, match="valid in its own process only"):
        pickle.dumps(vars(b))  # the address cannot travel


def test_integer_points_beyond_int64_are_named_as_unreachable():
    r = dc.DeltaRobot.paper()
    r.inverse(np.array([10, -480, 5]))  # an int64 point first
    with pytest.raises(UnreachableError):
        r.inverse(np.array([2**64 - 1, 0, 0], dtype=np.uint64))
    assert r.inverse(np.array([10, -480, 5])).tobytes() == r.inverse(np.array([10.0, -480, 5])).tobytes()
