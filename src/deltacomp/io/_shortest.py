"""Shortest round-trip text of float64 values, compiled: the bytes of Arrow's ``cast`` to string.

:func:`format_shortest` turns a ``(n,)`` float64 array into a ``pyarrow.StringArray`` whose
texts are byte-identical to ``pyarrow.compute.cast(pa.array(values), pa.string())`` (Arrow 26,
double-conversion's ``ToShortest`` layout), from a numba kernel instead of Arrow's formatter.

The digits
    The shortest decimal ``d1..dk * 10**e`` that reads back (round to nearest, ties to even) as
    the same double and, among those, the closest to it (ties of the last digit to even), found by
    the Ryu algorithm (U. Adams, "Ryu: fast float-to-string conversion", PLDI 2018): the interval
    of decimals that round to the value is scaled by ``2**e2 / 10**q`` with one 64 x 125-bit
    product per bound, exact enough (the paper's bound) that the floors of the three scaled values
    are exact; digits are then removed while the bounds' prefixes still differ. The tables of
    ``5**i`` (top 125 bits) and ``2**k / 5**i`` (rounded up, 125 bits) are computed here at import
    from Python integers and kept as two uint64 halves; numba has no 128-bit integer, so the
    64 x 64 -> 128-bit products are built from 32-bit halves.
The layout
    With ``E = e + k - 1`` (the scientific exponent): for ``-6 <= E < 10`` a plain decimal without
    a trailing ``.0`` (``0.000001``, ``1234.5678``, ``1000000000``, ``100``); otherwise
    ``d1.d2..dke+E`` / ``d1e-E`` (a point only if ``k > 1``, the exponent's sign always, no
    padding: ``1e-7``, ``1.2345678901e+10``, ``5e-324``). A minus sign for negative values and
    ``-0``; ``nan`` for every NaN (any sign or payload), ``inf`` / ``-inf``.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from .._chains import is_masked_array
from .._numba_cache import njit
from numpy.typing import NDArray

__all__ = ["format_shortest", "csv_lines", "MAX_BYTES_PER_VALUE", "text_buffer_bytes"]

#: The longest text of one value: ``-0.00000`` + 17 digits (``-1.2345678901234567e-308`` is 24).
MAX_BYTES_PER_VALUE = 25
#: Arrow's ``string`` type has int32 offsets: the data buffer may hold at most this many bytes.
OFFSET_LIMIT = 2**31 - 1

# -- tables (Python integers, once at import) ---------------------------------------------------

_BITS = 125  # the precision of both tables, as Ryu's float64 tables
# q for e2 >= 0 goes up to floor(969 * log10 2) - 1 = 290; i = -e2 - q for e2 < 0 up to 325
_INV_SIZE = 292
_POW_SIZE = 326


def _pow5_tables() -> tuple[NDArray[np.uint64], NDArray[np.uint64],
                             NDArray[np.uint64], NDArray[np.uint64]]:
    """``5**i`` to 125 bits and ``2**(bitlen(5**i) - 1 + 125) // 5**i + 1``, as (lo, hi) halves.

    Returns
    -------
    pow_lo, pow_hi : ndarray of uint64, shape (326,)
        ``floor(5**i / 2**(bitlen(5**i) - 125))`` (exact, shifted up, while ``5**i`` has fewer
        than 125 bits), its low and high 64 bits.
    inv_lo, inv_hi : ndarray of uint64, shape (292,)
        ``floor(2**(bitlen(5**q) - 1 + 125) / 5**q) + 1`` (at least the exact quotient, so the
        product's floor never falls one below the true value's), low and high 64 bits.
    """
    mask = (1 << 64) - 1
    pow_lo = np.empty(_POW_SIZE, np.uint64)
    pow_hi = np.empty(_POW_SIZE, np.uint64)
    for i in range(_POW_SIZE):
        p = 5**i
        shift = p.bit_length() - _BITS
        v = p >> shift if shift >= 0 else p << -shift
        pow_lo[i], pow_hi[i] = v & mask, v >> 64
    inv_lo = np.empty(_INV_SIZE, np.uint64)
    inv_hi = np.empty(_INV_SIZE, np.uint64)
    for q in range(_INV_SIZE):
        p = 5**q
        v = (1 << (p.bit_length() - 1 + _BITS)) // p + 1
        inv_lo[q], inv_hi[q] = v & mask, v >> 64
    return pow_lo, pow_hi, inv_lo, inv_hi


_POW5_LO, _POW5_HI, _POW5_INV_LO, _POW5_INV_HI = _pow5_tables()
_POW10 = np.array([10**i for i in range(20)], dtype=np.uint64)  # 10**19 < 2**64
# the ASCII digits of 0..99, two a row
_PAIRS = np.array([[48 + i // 10, 48 + i % 10] for i in range(100)], dtype=np.uint8)

# numba types a Python int literal as int64, and int64 mixed with uint64 becomes float64: every
# constant the uint64 arithmetic meets is a uint64 (globals are frozen into the machine code)
_U0 = np.uint64(0)
_U1 = np.uint64(1)
_U2 = np.uint64(2)
_U3 = np.uint64(3)
_U4 = np.uint64(4)
_U5 = np.uint64(5)
_U10 = np.uint64(10)
_U100 = np.uint64(100)
_U50 = np.uint64(50)
_U48 = np.uint64(48)  # '0'
_U32 = np.uint64(32)
_U52 = np.uint64(52)
_U63 = np.uint64(63)
_U64 = np.uint64(64)
_M32 = np.uint64(0xFFFFFFFF)
_M52 = np.uint64((1 << 52) - 1)
_M11 = np.uint64(0x7FF)

_OPTS = dict(cache=True, nogil=True, boundscheck=False, error_model="numpy")
# the helpers are small and run once a value: inlined into the kernel in numba's IR
_INLINE = dict(_OPTS, inline="always")


# -- the kernel ---------------------------------------------------------------------------------

@njit(**_INLINE)
def _log10_pow2(e: int) -> int:
    """``floor(e * log10(2))`` for ``0 <= e <= 1650`` (78913 = floor(2**18 log10 2))."""
    return (e * 78913) >> 18


@njit(**_INLINE)
def _log10_pow5(e: int) -> int:
    """``floor(e * log10(5))`` for ``0 <= e <= 2620`` (732923 = floor(2**20 log10 5))."""
    return (e * 732923) >> 20


@njit(**_INLINE)
def _pow5_bits(e: int) -> int:
    """``bitlen(5**e) = floor(e * log2(5)) + 1`` for ``0 <= e <= 3528``."""
    return ((e * 1217359) >> 19) + 1


@njit(**_INLINE)
def _umul128(a: np.uint64, b: np.uint64) -> tuple[np.uint64, np.uint64]:
    """The 128-bit product of two uint64 as (high, low) 64-bit words, from 32-bit halves."""
    a_lo = a & _M32
    a_hi = a >> _U32
    b_lo = b & _M32
    b_hi = b >> _U32
    ll = a_lo * b_lo
    lh = a_lo * b_hi
    hl = a_hi * b_lo
    hh = a_hi * b_hi
    # three terms below 2**32 each: the sum cannot overflow 64 bits
    mid = (ll >> _U32) + (lh & _M32) + (hl & _M32)
    lo = (mid << _U32) | (ll & _M32)
    hi = hh + (lh >> _U32) + (hl >> _U32) + (mid >> _U32)
    return hi, lo


@njit(**_INLINE)
def _shift3(w0: np.uint64, w1: np.uint64, w2: np.uint64, d: np.uint64) -> np.uint64:
    """``floor((w2 * 2**128 + w1 * 2**64 + w0) / 2**(64 + d))`` for ``0 < d < 64``, when it is
    below ``2**64`` (``w0`` only adds a fraction below one)."""
    return (w2 << (_U64 - d)) | (w1 >> d)


@njit(**_INLINE)
def _mul_shift_all(mv: np.uint64, mul_lo: np.uint64, mul_hi: np.uint64, j: int,
                   mm_shift: np.uint64) -> tuple[np.uint64, np.uint64, np.uint64]:
    """``floor(x * mul / 2**j)`` for ``x`` = ``mv``, ``mv + 2`` and ``mv - 1 - mm_shift``.

    ``mul = mul_hi * 2**64 + mul_lo < 2**126``, ``mv < 2**55``, ``64 < j < 128``. The products
    are exact 192-bit integers: ``(mv + 2) * mul`` and ``(mv - 1 - mm_shift) * mul`` are
    ``mv * mul`` plus ``2 mul`` and minus ``mul`` or ``2 mul`` (additions instead of four more
    64 x 64-bit products). Returns ``(vr, vp, vm)``.
    """
    h0, w0 = _umul128(mv, mul_lo)
    h2, l2 = _umul128(mv, mul_hi)
    w1 = h0 + l2
    w2 = h2 + (_U1 if w1 < h0 else _U0)
    d = np.uint64(j - 64)
    vr = _shift3(w0, w1, w2, d)
    # 2 * mul as two words (mul < 2**126: no third word)
    t_lo = mul_lo << _U1
    t_hi = (mul_hi << _U1) | (mul_lo >> _U63)
    # plus: (w0, w1, w2) + (t_lo, t_hi, 0)
    p0 = w0 + t_lo
    c = _U1 if p0 < w0 else _U0
    p1 = w1 + t_hi
    c1 = _U1 if p1 < w1 else _U0
    p1b = p1 + c
    c1 += _U1 if p1b < p1 else _U0
    vp = _shift3(p0, p1b, w2 + c1, d)
    # minus: (w0, w1, w2) - (s_lo, s_hi, 0) with s = mul or 2 mul
    if mm_shift == _U1:
        s_lo = t_lo
        s_hi = t_hi
    else:
        s_lo = mul_lo
        s_hi = mul_hi
    m0 = w0 - s_lo
    b = _U1 if w0 < s_lo else _U0
    m1 = w1 - s_hi
    b1 = _U1 if w1 < s_hi else _U0
    m1b = m1 - b
    b1 += _U1 if m1 < b else _U0
    vm = _shift3(m0, m1b, w2 - b1, d)
    return vr, vp, vm


@njit(**_INLINE)
def _pow5_factor(v: np.uint64) -> int:
    """The multiplicity of 5 in ``v > 0``."""
    count = 0
    while v % _U5 == _U0:
        v //= _U5
        count += 1
    return count


@njit(**_INLINE)
def _scale(e2: int) -> tuple[int, int, int, int]:
    """The decimal scale of ``mv * 2**e2`` (``mv = 4 m2``, ``e2`` already lowered by 2).

    Returns ``(q, e10, idx, j)``: the scaled values are ``floor(x * 2**e2 / 10**e10)`` computed
    as ``floor(x * table[idx] / 2**j)``. For ``e2 >= 0`` the divisor is ``10**q`` (``e10 = q``,
    one below ``floor(e2 log10 2)`` as in the paper), from ``2**(bitlen(5**q) - 1 + 125) / 5**q``:
    ``x * 2**(e2 - q) / 5**q``. For ``e2 < 0`` the factor is ``10**-e10`` with ``e10 = q + e2``,
    ``q`` one below ``floor(-e2 log10 5)``: ``x * 2**e2 * 2**(-e2 - q) * 5**i = x * 5**i / 2**q``
    with ``i = -e2 - q``, from the top 125 bits of ``5**i``. ``64 < j < 128`` for every double
    (``tests/test_io_shortest.py``).
    """
    if e2 >= 0:
        q = _log10_pow2(e2) - (1 if e2 > 3 else 0)
        return q, q, q, -e2 + q + _BITS + _pow5_bits(q) - 1
    q = _log10_pow5(-e2) - (1 if -e2 > 1 else 0)
    i = -e2 - q
    return q, q + e2, i, q - (_pow5_bits(i) - _BITS)


@njit(**_INLINE)
def _shortest(m2: np.uint64, e2: int, mm_shift: np.uint64) -> tuple[np.uint64, int]:
    """The shortest, closest decimal ``(digits, exponent)`` of ``m2 * 2**e2`` (``m2 > 0``).

    ``mm_shift`` is 1 when the gap to the next lower double equals the gap to the next higher one
    and 0 when it is half of it (the significand is a power of two above the smallest normal).
    """
    if -52 <= e2 <= 0 and (m2 & ((_U1 << np.uint64(-e2)) - _U1)) == _U0:
        # an integer below 2**53: its own digits (without trailing zeros) are the shortest, as
        # the doubles' spacing is at most 1 there and every shorter decimal is another integer
        v = m2 >> np.uint64(-e2)
        e = 0
        while v % _U10 == _U0:
            v //= _U10
            e += 1
        return v, e
    accept_bounds = (m2 & _U1) == _U0  # an even significand wins the ties of reading back
    # work on 4 * m2 so that the interval's bounds (half-way to the neighbours) are integers
    e2 -= 2
    mv = _U4 * m2
    mp = mv + _U2
    mm = mv - _U1 - mm_shift
    vm_trailing_zeros = False
    vr_trailing_zeros = False
    q, e10, idx, j = _scale(e2)
    if e2 >= 0:
        vr, vp, vm = _mul_shift_all(mv, _POW5_INV_LO[idx], _POW5_INV_HI[idx], j, mm_shift)
        if q <= 23:
            # the scaled mv (or mm, mp) is an integer iff 5**q divides it; 5**24 > 2**55 > mp,
            # so for larger q none is
            if mv % _U5 == _U0:
                vr_trailing_zeros = _pow5_factor(mv) >= q
            elif accept_bounds:
                vm_trailing_zeros = _pow5_factor(mm) >= q
            elif _pow5_factor(mp) >= q:
                vp -= _U1  # the upper bound is exact and excluded (odd significand)
    else:
        vr, vp, vm = _mul_shift_all(mv, _POW5_LO[idx], _POW5_HI[idx], j, mm_shift)
        if q <= 1:
            # mv, mp, mm times 5**i over at most 2: mv and mp even, hence exact; mm is even
            # (exact) only if mm_shift is 1
            vr_trailing_zeros = True
            if accept_bounds:
                vm_trailing_zeros = mm_shift == _U1
            else:
                vp -= _U1
        elif q < 63:
            # the scaled mv is exact iff 2**q divides mv (the power of 5 is an integer factor)
            vr_trailing_zeros = (mv & ((_U1 << np.uint64(q)) - _U1)) == _U0

    removed = 0
    last_digit = _U0
    if vm_trailing_zeros or vr_trailing_zeros:
        # rare: an exact bound or value, where ties and inclusive bounds need care
        while vp // _U10 > vm // _U10:
            vm_trailing_zeros = vm_trailing_zeros and vm % _U10 == _U0
            vr_trailing_zeros = vr_trailing_zeros and last_digit == _U0
            last_digit = vr % _U10
            vr //= _U10
            vp //= _U10
            vm //= _U10
            removed += 1
        if vm_trailing_zeros:
            # the lower bound is allowed and exact: drop its zeros too
            while vm % _U10 == _U0:
                vr_trailing_zeros = vr_trailing_zeros and last_digit == _U0
                last_digit = vr % _U10
                vr //= _U10
                vp //= _U10
                vm //= _U10
                removed += 1
        if vr_trailing_zeros and last_digit == _U5 and vr % _U2 == _U0:
            last_digit = np.uint64(4)  # exactly half-way: round to even
        round_up = (vr == vm and (not accept_bounds or not vm_trailing_zeros)) or last_digit >= _U5
    else:
        round_up = False
        # two digits at a time while the bounds' prefixes differ (floor(floor(x/10)/10) =
        # floor(x/100): the same digits as one at a time, half the divisions); the round-up
        # depends on the last removed digit, the higher of a pair
        while True:
            vp100 = vp // _U100
            vm100 = vm // _U100
            if vp100 <= vm100:
                break
            vr100 = vr // _U100
            round_up = vr - vr100 * _U100 >= _U50
            vr = vr100
            vp = vp100
            vm = vm100
            removed += 2
        if vp // _U10 > vm // _U10:  # at most one more: the prefixes of two more are equal
            round_up = vr % _U10 >= _U5
            vr //= _U10
            vp //= _U10
            vm //= _U10
            removed += 1
        round_up = round_up or vr == vm  # vm itself is below the interval
    return vr + (_U1 if round_up else _U0), e10 + removed


@njit(**_INLINE)
def _decimal_length(v: np.uint64) -> int:
    """The number of decimal digits of ``0 < v < 10**17``.

    From the most: most doubles have 15 to 17 digits, and data of short decimals is regular
    enough for the branches to be predicted.
    """
    k = 17
    while k > 1 and v < _POW10[k - 1]:
        k -= 1
    return k


@njit(**_OPTS)
def write_texts(bits: NDArray[np.uint64], kinds: NDArray[np.int64],
                text_offsets: NDArray[np.int64], text_data: NDArray[np.uint8], lines: bool,
                offsets: NDArray[np.int32], data: NDArray[np.uint8]) -> int:
    """Write the rows of a table of float and text columns: the floats' shortest texts, the text
    cells copied, as separate texts (Arrow's string layout) or as CSV lines.

    Parameters
    ----------
    bits : ndarray of uint64, shape (kf, n)
        The IEEE bit patterns (float64 viewed as uint64) of the float columns, one a row.
    kinds : ndarray of int64, shape (k,)
        The columns of a row, in order: ``j >= 0`` is float column ``j`` (``bits[j]``), ``j < 0``
        text column ``-1 - j``.
    text_offsets : ndarray of int64, shape (kt, n + 1)
        Cell ``r`` of text column ``t`` is ``text_data[text_offsets[t, r]:text_offsets[t, r + 1]]``;
        its shape gives ``n`` also without text columns (``kt = 0``).
    text_data : ndarray of uint8
        The text columns' bytes.
    lines : bool
        True: CSV lines, ``,`` between the columns and ``\\n`` after each row (``offsets`` is not
        written); False: the texts one after the other, ``offsets`` Arrow's offsets of the
        ``n * k`` texts in row order (text ``i`` is ``data[offsets[i]:offsets[i + 1]]``).
    offsets : ndarray of int32, shape (n k + 1,), or (1,) for lines
    data : ndarray of uint8, shape (>= 25 n kf + the text bytes + n k,)
        The text bytes (ASCII for the floats).

    Returns
    -------
    int
        The number of bytes written.

    Notes
    -----
    Every store into ``data`` is in this one function: an array passed to a helper (inlined or
    not) costs two atomic reference-count updates a value in numba (measured: ~12 % of the
    time), so the helpers only compute numbers. One kernel for both layouts: the bytes of a float
    are the same in a line and in a string array.
    """
    # positions are unsigned: numba then adds no wrap-around of negative indices to the
    # stores (measured: ~4 ns a number)
    pos = _U0
    offsets[0] = 0
    ncol = kinds.shape[0]
    for i in range(text_offsets.shape[1] - 1):
        for at in range(ncol):  # (the float text below uses c, k, e, v, p, r, x)
            col = kinds[at]
            if col < 0:
                t = -1 - col
                q = np.uint64(text_offsets[t, i])
                q_end = np.uint64(text_offsets[t, i + 1])
                while q < q_end:  # unsigned, as pos: no wrap-around of negative indices
                    data[pos] = text_data[q]
                    pos += _U1
                    q += _U1
            else:
                b = bits[col, i]
                step = b >> _U63  # 1 if negative
                ieee_m = b & _M52
                ieee_e = int((b >> _U52) & _M11)
                # always write a '-' and step over it only if negative: the sign of random
                # data is a branch the CPU cannot predict
                data[pos] = 45
                if ieee_e == 0x7FF:
                    if ieee_m != _U0:  # any NaN, whatever its sign and payload
                        data[pos] = 110
                        data[pos + _U1] = 97
                        data[pos + _U2] = 110
                    else:
                        pos += step
                        data[pos] = 105
                        data[pos + _U1] = 110
                        data[pos + _U2] = 102
                    pos += _U3
                elif ieee_e == 0 and ieee_m == _U0:
                    pos += step
                    data[pos] = 48
                    pos += _U1
                else:
                    pos += step
                    if ieee_e == 0:
                        m2 = ieee_m
                        e2 = 1 - 1023 - 52
                    else:
                        m2 = ieee_m | (_U1 << _U52)
                        e2 = ieee_e - 1023 - 52
                    mm_shift = _U1 if (ieee_m != _U0 or ieee_e <= 1) else _U0
                    v, e = _shortest(m2, e2, mm_shift)
                    k = _decimal_length(v)
                    E = e + k - 1
                    # the layout: [0.000] d1..dk with a '.' before the last nfrac digits, then
                    # e zeros (a plain integer) or the exponent
                    plain = -6 <= E < 10
                    if plain and E < 0:  # 0.000ddd
                        data[pos] = 48
                        data[pos + _U1] = 46
                        pos += _U2
                        for _ in range(-E - 1):
                            data[pos] = 48
                            pos += _U1
                        nfrac = 0
                    elif plain:
                        nfrac = -e if e < 0 else 0
                    else:
                        nfrac = k - 1
                    # the digits from the last, two per division (a pair table), the point on the way
                    end = pos + np.uint64(k + (1 if nfrac > 0 else 0))
                    p = end
                    c = nfrac
                    while c >= 2:
                        r = v % _U100
                        v //= _U100
                        p -= _U2
                        data[p] = _PAIRS[r, 0]
                        data[p + _U1] = _PAIRS[r, 1]
                        c -= 2
                    if c == 1:
                        p -= _U1
                        data[p] = _U48 + v % _U10
                        v //= _U10
                    if nfrac > 0:
                        p -= _U1
                        data[p] = 46  # '.'
                    while v >= _U100:
                        r = v % _U100
                        v //= _U100
                        p -= _U2
                        data[p] = _PAIRS[r, 0]
                        data[p + _U1] = _PAIRS[r, 1]
                    if v >= _U10:
                        data[p - _U2] = _PAIRS[v, 0]
                        data[p - _U1] = _PAIRS[v, 1]
                    else:
                        data[p - _U1] = _U48 + v
                    pos = end
                    if plain:
                        for _ in range(e):  # none unless an integer with trailing zeros
                            data[pos] = 48
                            pos += _U1
                    else:
                        data[pos] = 101  # 'e'
                        data[pos + _U1] = 43 if E >= 0 else 45  # '+', '-'
                        pos += _U2
                        x = np.uint64(E if E >= 0 else -E)
                        if x >= _U100:
                            data[pos] = _U48 + x // _U100
                            x %= _U100
                            data[pos + _U1] = _PAIRS[x, 0]
                            data[pos + _U2] = _PAIRS[x, 1]
                            pos += _U3
                        elif x >= _U10:
                            data[pos] = _PAIRS[x, 0]
                            data[pos + _U1] = _PAIRS[x, 1]
                            pos += _U2
                        else:
                            data[pos] = _U48 + x
                            pos += _U1
            if lines:
                data[pos] = 44 if at < ncol - 1 else 10  # ',' or '\n'
                pos += _U1
            else:
                offsets[i * ncol + at + 1] = pos
    return int(pos)


# -- the Python entry points --------------------------------------------------------------------

_FLOAT_ONLY = np.zeros(1, np.int64)  # one float column
_NO_TEXT = np.zeros(0, np.uint8)


def text_buffer_bytes(n: int, limit: int | None = None) -> int:
    """The worst-case data buffer of ``n`` texts, refused if int32 offsets cannot address it.

    Parameters
    ----------
    n : int
        The number of values.
    limit : int, optional
        The largest buffer allowed; default :data:`OFFSET_LIMIT` (Arrow's int32 offsets:
        ``2**31 - 1``), read at the call.

    Returns
    -------
    int
        ``n * MAX_BYTES_PER_VALUE``.

    Raises
    ------
    ValueError
        If that is above ``limit``.
    """
    if limit is None:
        limit = OFFSET_LIMIT
    size = int(n) * MAX_BYTES_PER_VALUE
    if size > limit:
        raise ValueError(
            f"format_shortest: {n} values of shape ({n},) may need {size} bytes of text, above "
            f"the {limit} bytes a pyarrow string array can hold (int32 offsets); format them in "
            f"chunks of at most {limit // MAX_BYTES_PER_VALUE} values")
    return size


def format_shortest(values: NDArray[np.float64] | Any) -> Any:
    """The shortest round-trip texts of float64 values, byte for byte Arrow's ``cast`` to string.

    Parameters
    ----------
    values : array_like of float64, shape (n,)
        The values (any unit: the text is of the number). Non-contiguous arrays are copied;
        other real float types are converted to float64 first, as Arrow's writer does.

    Returns
    -------
    pyarrow.StringArray
        Length ``n``, no nulls: ``pc.cast(pa.array(values), pa.string())``'s texts.

    Raises
    ------
    ValueError
        If ``values`` is not 1-D real floating point, or ``n`` values could need more text than
        int32 offsets address (``n * 25 > 2**31 - 1``).
    """
    import pyarrow as pa

    arr = np.asarray(values)
    if arr.ndim != 1:
        raise ValueError(f"format_shortest: expected a 1-D array of shape (n,), got shape {arr.shape}")
    if arr.dtype.kind != "f":
        raise ValueError(f"format_shortest: expected float64 values, got dtype {arr.dtype}")
    n = arr.shape[0]
    size = text_buffer_bytes(n)
    bits = np.ascontiguousarray(arr, dtype=np.float64).view(np.uint64)
    # the worst case, so one pass writes everything, in buffers of Arrow's memory pool so that
    # the unused tail goes back at once (resized in place: measured as fast as slicing a numpy
    # buffer, which would keep the whole worst case alive with the array)
    offsets = pa.allocate_buffer(4 * (n + 1))
    data = pa.allocate_buffer(size, resizable=True)
    used = write_texts(bits.reshape(1, n), _FLOAT_ONLY, np.zeros((0, n + 1), np.int64), _NO_TEXT,
                       False, np.frombuffer(offsets, dtype=np.int32),
                       np.frombuffer(data, dtype=np.uint8))
    # the numpy views above are gone: resizing may move the memory
    data.resize(used)
    return pa.StringArray.from_buffers(n, offsets, data)


def csv_lines(columns: Sequence[Any]) -> NDArray[np.uint8]:
    """The CSV lines of a table none of whose cells needs quotes: ``,`` between the cells and
    ``\\n`` after each row, the float columns' cells their shortest round-trip texts (the bytes of
    :func:`format_shortest`), the text columns' copied.

    Parameters
    ----------
    columns : sequence of (ndarray of float64, shape (n,)) or pyarrow string / float64 arrays
        The columns in order (Arrow's chunked arrays too), without nulls or masks; no text cell
        may need quotes (the caller's check: they are copied as they are).

    Returns
    -------
    ndarray of uint8, shape (bytes,)
        The lines' bytes (ASCII for the numbers).

    Raises
    ------
    ValueError
        If the columns are not all of one length ``n``, a NumPy column is not 1-D float64 or is
        masked, or an Arrow column is not string or float64 or has nulls.
    """
    import pyarrow as pa

    if not columns:
        raise ValueError("csv_lines: expected at least one column, got none")
    n = len(columns[0])
    kinds = np.empty(len(columns), np.int64)
    floats, texts = [], []
    for c, col in enumerate(columns):
        if len(col) != n:
            raise ValueError(f"csv_lines: column {c} has {len(col)} values, column 0 has {n}")
        if isinstance(col, pa.ChunkedArray):
            col = col.combine_chunks()
        if isinstance(col, pa.Array):
            if col.null_count or not (pa.types.is_string(col.type) or pa.types.is_float64(col.type)):
                raise ValueError(f"csv_lines: column {c}: expected a string or float64 array "
                                 f"without nulls, got {col.type} with {col.null_count} nulls")
            if pa.types.is_string(col.type):
                kinds[c] = -1 - len(texts)
                texts.append(col)
                continue
            col = col.to_numpy()
        if is_masked_array(col):
            raise ValueError(f"csv_lines: column {c}: a masked array (write its values or "
                             "their text: the mask would be lost)")
        arr = np.asarray(col)
        if arr.ndim != 1 or arr.dtype != np.float64:
            raise ValueError(f"csv_lines: column {c}: expected float64 of shape ({n},), got "
                             f"{arr.dtype} of shape {arr.shape}")
        kinds[c] = len(floats)
        floats.append(arr)
    bits = np.empty((len(floats), n), np.float64)
    for j, arr in enumerate(floats):
        bits[j] = arr
    text_offsets = np.empty((len(texts), n + 1), np.int64)
    parts, base = [], 0
    for t, col in enumerate(texts):
        buf = col.buffers()
        offs = np.frombuffer(buf[1], dtype=np.int32)[col.offset: col.offset + n + 1]
        lo, hi = int(offs[0]), int(offs[-1])
        text_offsets[t] = offs
        text_offsets[t] += base - lo
        parts.append(np.frombuffer(buf[2], dtype=np.uint8)[lo:hi] if hi > lo else _NO_TEXT)
        base += hi - lo
    text_data = np.concatenate(parts) if parts else _NO_TEXT
    # sized before it is made: every float at its longest, every cell's separator
    data = np.empty(base + n * (MAX_BYTES_PER_VALUE * len(floats) + len(columns)), np.uint8)
    used = write_texts(bits.view(np.uint64), kinds, text_offsets, text_data, True,
                       np.zeros(1, np.int32), data)
    return data[:used]
