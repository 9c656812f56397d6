"""The compiled shortest round-trip formatter (:mod:`deltacomp.io._shortest`): byte for byte
Arrow's ``cast`` to string on special values, every power of 10 and 2 and their neighbours,
integers, the layout thresholds, a million random bit patterns and a million values in each
typical range, decimals of 1..17 significant digits, and any float Hypothesis draws; the texts
read back to the same bits; the 125-bit arithmetic checked against Python integers."""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from deltacomp.io import _shortest as S
from deltacomp.io._shortest import MAX_BYTES_PER_VALUE, format_shortest, text_buffer_bytes


def arrow_text(x: np.ndarray) -> pa.StringArray:
    return pc.cast(pa.array(np.asarray(x, dtype=np.float64)), pa.string())


def assert_same(x) -> pa.StringArray:
    """Ours equals Arrow's, byte for byte; on failure the first differences with their bits."""
    x = np.asarray(x, dtype=np.float64)
    ours = format_shortest(x)
    ref = arrow_text(x)
    assert ours.type == pa.string() and len(ours) == len(x) and ours.null_count == 0
    if not ours.equals(ref):
        bad = np.flatnonzero(~np.asarray(pc.equal(ours, ref), dtype=bool))
        shown = [(hex(int(x[i:i + 1].view(np.uint64)[0])), ours[i].as_py(), ref[i].as_py())
                 for i in bad[:10]]
        pytest.fail(f"{len(bad)} of {len(x)} texts differ from Arrow's (bits, ours, Arrow): {shown}")
    return ours


def assert_round_trip(x: np.ndarray, text: pa.StringArray) -> None:
    """The texts read back (Arrow's correctly rounded parser) to the same bits; NaN to NaN."""
    back = pc.cast(text, pa.float64()).to_numpy()
    nan = np.isnan(x)
    assert np.array_equal(np.isnan(back), nan)
    assert np.array_equal(back[~nan].view(np.uint64), x[~nan].view(np.uint64))


def with_neighbours(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    with np.errstate(over="ignore"):  # the neighbours of the largest double: inf
        return np.concatenate([x, np.nextafter(x, np.inf), np.nextafter(x, -np.inf), -x])


# -- the layout: literal texts --------------------------------------------------------------------

LAYOUT = [
    (0.0, "0"), (-0.0, "-0"), (1.0, "1"), (100.0, "100"), (123456.0, "123456"),
    (1e9, "1000000000"), (1234.5678, "1234.5678"), (0.000001, "0.000001"),
    (0.0000015, "0.0000015"), (1e-7, "1e-7"), (1.234e-7, "1.234e-7"), (1e10, "1e+10"),
    (1.2345678901e10, "1.2345678901e+10"), (2.0**53, "9.007199254740992e+15"),
    (5e-324, "5e-324"), (1.7976931348623157e308, "1.7976931348623157e+308"),
    (-2.5, "-2.5"), (0.1, "0.1"), (1e100, "1e+100"), (-1e-100, "-1e-100"),
    (1234567890.5, "1234567890.5"), (9999999999.0, "9999999999"), (12345678901.0, "1.2345678901e+10"),
    (math.inf, "inf"), (-math.inf, "-inf"), (math.nan, "nan"),
]


def test_layout_literals():
    x = np.array([v for v, _ in LAYOUT])
    assert format_shortest(x).to_pylist() == [t for _, t in LAYOUT]
    assert_same(x)


def rule_from_repr(x: float) -> str:
    """The layout rule applied to Python's shortest digits (``repr``), independent of Arrow."""
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    sign = "-" if math.copysign(1.0, x) < 0 else ""
    if x == 0:
        return sign + "0"
    mant, _, exp = repr(abs(x)).partition("e")
    ip, _, fp = mant.partition(".")
    all_digits = ip + fp
    lead = len(all_digits) - len(all_digits.lstrip("0"))
    E = len(ip) - 1 - lead + (int(exp) if exp else 0)  # the scientific exponent
    d = all_digits.strip("0")
    if -6 <= E < 10:
        if E >= len(d) - 1:
            text = d + "0" * (E - len(d) + 1)
        elif E >= 0:
            text = d[:E + 1] + "." + d[E + 1:]
        else:
            text = "0." + "0" * (-E - 1) + d
    else:
        text = d[0] + ("." + d[1:] if len(d) > 1 else "") + "e" + ("+" if E >= 0 else "-") + str(abs(E))
    return sign + text


def test_layout_rule_on_python_digits():
    """The rule as specified (plain for -6 <= E < 10, else d.ddde+-E) on Python's digits gives
    our texts: the layout does not only agree with this Arrow version by accident."""
    rng = np.random.default_rng(11)
    x = np.concatenate([rng.integers(0, 2**64, 20_000, dtype=np.uint64).view(np.float64),
                        rng.uniform(-1, 1, 20_000) * 10.0 ** rng.integers(-12, 14, 20_000),
                        10.0 ** np.arange(-20, 21), [v for v, _ in LAYOUT]])
    assert format_shortest(x).to_pylist() == [rule_from_repr(v) for v in x.tolist()]


def test_special_values():
    nans = np.array([0x7FF8000000000000, 0xFFF8000000000000, 0x7FF0000000000001, 0xFFF0000000000001,
                     0x7FFFFFFFFFFFFFFF, 0xFFFFFFFFFFFFFFFF, 0x7FF4000000000000, 0xFFF00000DEADBEEF],
                    dtype=np.uint64).view(np.float64)
    assert format_shortest(nans).to_pylist() == ["nan"] * len(nans)
    fi = np.finfo(np.float64)
    special = np.array([0.0, -0.0, np.inf, -np.inf, 5e-324, -5e-324, fi.smallest_normal,
                        np.nextafter(fi.smallest_normal, 0), fi.max, -fi.max, fi.eps, 1.0, -1.0])
    text = assert_same(np.concatenate([special, with_neighbours(special[4:]), nans]))
    assert text[: 4].to_pylist() == ["0", "-0", "inf", "-inf"]


def test_powers_of_ten_and_neighbours():
    x = np.array([float(f"1e{k}") for k in range(-330, 309)])
    x = with_neighbours(x)
    assert_round_trip(x, assert_same(x))


def test_powers_of_two_and_neighbours():
    x = with_neighbours(np.ldexp(1.0, np.arange(-1074, 1024)))
    x = x[np.isfinite(x)]
    assert_round_trip(x, assert_same(x))


def test_integers():
    small = np.arange(0, 10001, dtype=np.float64)
    text = assert_same(np.concatenate([small, -small]))
    assert text[:10001].to_pylist() == [str(i) for i in range(10001)]  # no ".0", no exponent < 1e10
    rng = np.random.default_rng(53)
    # the integer path (every integer below 2**53) and its edges: random integers of every size,
    # with trailing zeros, and the half-integers and non-integers next to them
    ints = np.concatenate([rng.integers(1, 2**53, 100_000).astype(np.float64),
                           np.floor(2.0 ** rng.uniform(0, 53, 100_000)),
                           rng.integers(1, 10**6, 50_000) * 10.0 ** rng.integers(0, 10, 50_000)])
    ints = ints[ints < 2**53]
    near = with_neighbours(np.concatenate([ints, ints + 0.5]))
    assert_round_trip(near, assert_same(near))
    plain = ints[ints < 1e10]  # below 1e10 the text is the integer's digits
    assert format_shortest(plain).to_pylist() == [str(int(v)) for v in plain.tolist()]
    around = 2.0**53 + np.arange(-3000, 3000, dtype=np.float64)
    assert_same(with_neighbours(np.concatenate([around, 2.0**54 + np.arange(-50, 50) * 2.0,
                                                10.0**np.arange(0, 23)])))


def test_layout_thresholds():
    """E = -7, -6 (the first plain), 9 (the last plain) and 10, with 1..17 digits and the
    doubles on either side of each decade boundary."""
    digits = ["1", "15", "123", "9999", "123456789", "1234567890123456", "12345678901234567",
              "99999999999999999", "5", "25"]
    vals = [float(f"{d[0]}.{d[1:]}e{E}" if len(d) > 1 else f"{d}e{E}") for d in digits
            for E in (-8, -7, -6, -5, 8, 9, 10, 11)]
    edges = [float(f"1e{E}") for E in (-7, -6, -5, 9, 10, 11)]
    x = with_neighbours(np.array(vals + edges))
    text = assert_same(x).to_pylist()
    assert "0.000001" in text and "1e-7" in text and "1000000000" in text and "1e+10" in text
    assert format_shortest(np.nextafter(np.array([1e-6]), 0)).to_pylist() == ["9.999999999999997e-7"]
    assert format_shortest(np.nextafter(np.array([1e10]), 0)).to_pylist() == ["9999999999.999998"]


def test_random_bit_patterns():
    x = np.random.default_rng(20181).integers(0, 2**64, 10**6, dtype=np.uint64).view(np.float64)
    assert_round_trip(x, assert_same(x))


def test_random_subnormals_and_small_exponents():
    rng = np.random.default_rng(7)
    sub = rng.integers(0, 2**52, 200_000, dtype=np.uint64).view(np.float64)
    # exponent fields 1..70: the e2 < 0 branch with its smallest q (exact-value checks)
    low = (rng.integers(1, 71, 200_000, dtype=np.uint64) << np.uint64(52)) | rng.integers(
        0, 2**52, 200_000, dtype=np.uint64)
    x = np.concatenate([sub, low.view(np.float64)])
    assert_round_trip(x, assert_same(x))


@pytest.mark.parametrize("lo, hi", [(-1000.0, 1000.0), (-180.0, 180.0), (-np.pi, np.pi),
                                    (-1e-9, 1e-9)])
def test_uniform_typical_ranges(lo, hi):
    x = np.random.default_rng(int(hi * 1e12) % 2**32).uniform(lo, hi, 10**6)
    assert_round_trip(x, assert_same(x))


def test_rounded_measurements():
    """Values as written by hand or rounded (mm to 3 decimals, degrees to 6): short decimals."""
    rng = np.random.default_rng(3)
    x = np.concatenate([np.round(rng.uniform(-1000, 1000, 200_000), 3),
                        np.round(rng.uniform(-180, 180, 200_000), 6)])
    assert_same(x)


def test_significant_digits_1_to_17():
    """d significant digits times 10**E: Arrow's text; and for d <= 15 (in the normal range)
    exactly those digits, independent of Arrow (two decimals of at most 15 digits are never the
    same double, so no shorter text reads back to it)."""
    rng = np.random.default_rng(17)
    strings, expected = [], []
    for d in range(1, 18):
        mant = rng.integers(10 ** (d - 1), 10**d, 400, dtype=np.int64)
        exps = rng.integers(-300, 290, 400)
        for m, e in zip(mant.tolist(), exps.tolist()):
            strings.append(f"{m}e{e}")
            expected.append(str(m).rstrip("0") if d <= 15 else None)
    x = np.array([float(s) for s in strings])
    text = assert_same(x).to_pylist()
    for t, digits in zip(text, expected):
        if digits is None:
            continue
        mant = t.split("e")[0].replace(".", "").lstrip("-").lstrip("0").rstrip("0")
        assert mant == digits, (t, digits)


def test_ties_and_exact_bounds():
    """Significands that are multiples of high powers of 5 (the scaled value or a bound exact),
    where the last digit's tie and the interval's inclusive ends decide."""
    vals = []
    for base in (5**21, 5**22, 5**23):
        for c in range(1, 2**53 // base + 1):
            vals.extend(math.ldexp(c * base, e) for e in range(-60, 200) if c * base < 2**53)
    x = with_neighbours(np.array(vals))
    assert_round_trip(x, assert_same(x))


finite = st.floats(allow_nan=False, allow_infinity=False)


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True) | st.integers(0, 2**64 - 1).map(
    lambda b: float(np.array([b], np.uint64).view(np.float64)[0])), min_size=1, max_size=40))
def test_any_float_equals_arrow_and_reads_back(xs):
    x = np.array(xs, dtype=np.float64)
    text = assert_same(x)
    for v, t in zip(x.tolist(), text.to_pylist()):
        if math.isnan(v):
            assert t == "nan"
        else:
            assert np.array([float(t)]).view(np.uint64)[0] == np.array([v]).view(np.uint64)[0], t


@given(hnp.arrays(np.float64, st.integers(0, 30), elements=finite), st.integers(1, 4))
def test_strided_input(x, step):
    assert format_shortest(x[::step]).equals(arrow_text(x[::step]))


# -- input forms -----------------------------------------------------------------------------------

def test_empty_and_non_contiguous():
    empty = format_shortest(np.empty(0))
    assert len(empty) == 0 and empty.type == pa.string()
    empty.validate(full=True)
    X = np.random.default_rng(1).uniform(-500, 500, (1000, 3))
    for col in (X[:, 1], X[::-1, 0], X.ravel()[::7]):
        assert not col.flags.c_contiguous
        text = assert_same(col)
        text.validate(full=True)


def test_float32_is_formatted_as_float64():
    """As the point-file writer does (it converts to float64 first): the float64's digits."""
    x = np.array([0.1, 1.5, -3.25, 1e-7], dtype=np.float32)
    assert format_shortest(x).equals(arrow_text(x.astype(np.float64)))
    assert format_shortest(x)[0].as_py() == "0.10000000149011612"


@pytest.mark.parametrize("bad, match", [
    (np.zeros((2, 3)), r"expected a 1-D array of shape \(n,\), got shape \(2, 3\)"),
    (np.float64(1.0), r"got shape \(\)"),
    (np.arange(3), "expected float64 values, got dtype int64"),
    (np.array(["1.0"]), "got dtype <U3"),
])
def test_bad_input(bad, match):
    with pytest.raises(ValueError, match=match):
        format_shortest(bad)


def test_int32_offsets_limit():
    """The worst case of n texts must be addressable by int32 offsets: checked before anything is
    allocated (with the real limit by the size helper, then end to end with a small limit)."""
    n_max = (2**31 - 1) // MAX_BYTES_PER_VALUE
    assert text_buffer_bytes(n_max) == n_max * MAX_BYTES_PER_VALUE
    with pytest.raises(ValueError, match=rf"{n_max + 1} values of shape \({n_max + 1},\) may need "
                                         rf"{(n_max + 1) * 25} bytes.*above the 2147483647 bytes"):
        text_buffer_bytes(n_max + 1)


def test_limit_end_to_end(monkeypatch):
    monkeypatch.setattr(S, "OFFSET_LIMIT", 100)
    # four of the longest texts fill the 100 bytes exactly
    assert format_shortest(np.full(4, -1.2345678901234567e-6)).to_pylist() == [
        "-0.0000012345678901234567"] * 4
    with pytest.raises(ValueError, match=r"shape \(5,\)"):
        format_shortest(np.zeros(5))


def test_worst_case_length_is_25():
    """The longest texts: a minus, ``0.00000`` and 17 digits (25), and ``-d.16 digits e-3xx``
    (24): the buffer of 25 a value is enough and not a byte too generous."""
    x = np.array([-1.2345678901234567e-6, -1.2345678901234567e-300, -2.2250738585072014e-308])
    lengths = [len(t) for t in format_shortest(x).to_pylist()]
    assert lengths == [25, 24, 24]
    assert_same(x)


# -- the arithmetic under it, against Python integers ---------------------------------------------

def test_log_approximations_exact():
    for e in range(0, 1651):
        assert S._log10_pow2(e) == len(str(2**e)) - 1
    for e in range(0, 1200):
        assert S._log10_pow5(e) == len(str(5**e)) - 1
    for e in range(0, 400):
        assert S._pow5_bits(e) == (5**e).bit_length()


def test_tables():
    for i in (0, 1, 27, 54, 55, 100, 325):
        p = 5**i
        v = int(S._POW5_HI[i]) << 64 | int(S._POW5_LO[i])
        shift = p.bit_length() - 125
        assert v.bit_length() == 125 and v == (p >> shift if shift >= 0 else p << -shift)
    for q in (0, 1, 50, 291):
        v = int(S._POW5_INV_HI[q]) << 64 | int(S._POW5_INV_LO[q])
        exact = 2 ** ((5**q).bit_length() - 1 + 125)
        assert (v - 1) * 5**q <= exact < v * 5**q


def test_scale_covers_every_double():
    """For every binary exponent of a double: the table index is in range and ``64 < j < 128``
    (what the 192-bit shift assumes), and the scaled value fits 64 bits."""
    for e2 in range(1 - 1023 - 52 - 2, 2046 - 1023 - 52 - 2 + 1):
        q, e10, idx, j = S._scale(e2)
        table = S._POW5_INV_LO if e2 >= 0 else S._POW5_LO
        assert 0 <= idx < len(table), e2
        assert 64 < j < 128, (e2, j)
        mul = int((S._POW5_INV_HI if e2 >= 0 else S._POW5_HI)[idx]) << 64 | int(table[idx])
        assert ((4 * (2**53 - 1) + 2) * mul) >> j < 2**64


def test_products_against_python_integers():
    rng = np.random.default_rng(5)
    edge = [0, 1, 2**32 - 1, 2**32, 2**63, 2**64 - 1]
    a = np.array(edge + rng.integers(0, 2**64, 300, dtype=np.uint64).tolist(), dtype=np.uint64)
    b = np.array(edge[::-1] + rng.integers(0, 2**64, 300, dtype=np.uint64).tolist(), dtype=np.uint64)
    for x, y in zip(a, b):
        hi, lo = S._umul128(x, y)
        assert int(hi) << 64 | int(lo) == int(x) * int(y)
    for _ in range(300):
        e2 = int(rng.integers(-1076, 970))
        m2 = int(rng.integers(1, 2**53))
        shift = np.uint64(int(rng.integers(0, 2)))
        q, e10, idx, j = S._scale(e2)
        lo_t, hi_t = (S._POW5_INV_LO, S._POW5_INV_HI) if e2 >= 0 else (S._POW5_LO, S._POW5_HI)
        mul = int(hi_t[idx]) << 64 | int(lo_t[idx])
        mv = 4 * m2
        got = S._mul_shift_all(np.uint64(mv), lo_t[idx], hi_t[idx], j, shift)
        want = [(x * mul) >> j for x in (mv, mv + 2, mv - 1 - int(shift))]
        assert [int(g) for g in got] == want


# -- whole CSV lines (csv_lines: the point-file writer's compiled path) ---------------------------

def arrow_lines(columns) -> bytes:
    """What Arrow's CSV writer makes of the same columns (floats cast to text by Arrow)."""
    import io

    import pyarrow.csv as pcsv

    cols = [c if isinstance(c, pa.Array) else arrow_text(c) for c in columns]
    buf = io.BytesIO()
    pcsv.write_csv(pa.table(cols, names=[f"c{i}" for i in range(len(cols))]), buf,
                   write_options=pcsv.WriteOptions(include_header=False, quoting_style="none"))
    return buf.getvalue()


@given(st.integers(0, 40), st.lists(st.sampled_from("ft"), min_size=1, max_size=6),
       st.integers(0, 2**32 - 1))
def test_csv_lines_equal_arrows_writer(n, kinds, seed):
    """Any order of float and text columns, texts of any length (empty cells too), sliced
    arrays (an offset into their buffers): the bytes of Arrow's writer."""
    rng = np.random.default_rng(seed)
    columns = []
    for k in kinds:
        if k == "f":
            columns.append(rng.integers(0, 2**64, n, dtype=np.uint64).view(np.float64))
        else:
            cells = ["".join(rng.choice(list("ab19.-e x"), rng.integers(0, 6))) for _ in range(n + 3)]
            columns.append(pa.array(cells, pa.string()).slice(int(rng.integers(0, 4)), n))
    assert S.csv_lines(columns).tobytes() == arrow_lines(columns)


def test_csv_lines_take_arrow_columns_chunked_or_not():
    """Arrow float64 and string arrays, chunked or not, as their NumPy / string counterparts."""
    x = np.array([1.0, -2.5, 1e-7, np.inf])
    text = pa.array(["a", "", "b c", "d"])
    ref = S.csv_lines([text, x]).tobytes()
    for f, t in [(pa.array(x), text), (pa.chunked_array([x[:1], x[1:]]), pa.chunked_array([text])),
                 (pa.chunked_array([x]), pa.chunked_array([text[:2], text[2:]]))]:
        assert S.csv_lines([t, f]).tobytes() == ref == arrow_lines([text, x])


def test_csv_lines_of_typical_point_rows():
    """Three pass-through text columns and three angle columns, 50,000 rows (a CLI chunk):
    Arrow's bytes, and each line reads back to the same floats."""
    rng = np.random.default_rng(7)
    xyz = rng.uniform(-500, 500, (50_000, 3))
    texts = [arrow_text(xyz[:, i]) for i in range(3)]
    theta = [rng.uniform(-180, 180, 50_000) for _ in range(3)]
    out = S.csv_lines(texts + theta).tobytes()
    assert out == arrow_lines(texts + theta)
    back = np.array([[float(v) for v in line.split(",")] for line in out.decode().splitlines()])
    assert np.array_equal(back, np.column_stack([xyz] + theta))


@pytest.mark.parametrize("columns, match", [
    ([], "at least one column"),
    ([np.zeros(3), np.zeros(2)], r"column 1 has 2 values, column 0 has 3"),
    ([np.zeros((3, 1))], r"column 0: expected float64 of shape \(3,\), got float64 of shape \(3, 1\)"),
    ([np.arange(3)], "got int64"),
    ([pa.array([1, 2])], "expected a string or float64 array without nulls, got int64"),
    ([pa.array(["a", None])], "with 1 nulls"),
    ([pa.chunked_array([pa.array([1.0, None, 2.5])])], "got double with 1 nulls"),
    ([np.ma.masked_array([1.0, 2.0], mask=[False, True])], "a masked array"),
])
def test_csv_lines_bad_input(columns, match):
    with pytest.raises(ValueError, match=match):
        S.csv_lines(columns)
