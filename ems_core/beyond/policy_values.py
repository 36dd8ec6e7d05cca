"""The value functions of a policy file: a compressed slab per step, float32 where the decisions were checked identical.

Each V_t (t = 1..T−1) is stored as the differences of its numbers' bit patterns along SoC,
byte plane by byte plane, deflated: lossless, and small because V is smooth. The layout,
the check and its sample of states: docs/policy-format.md, "The value functions".
"""

from __future__ import annotations

import dataclasses
import zlib

import numpy as np

from ems_core import progress

#: states per step on which float32 values must decide as the float64 ones, and their seed
CHECK_STATES = 32
CHECK_SEED = 20_262
#: the deflate level: the fastest, since the files are small at any level and the export's time counts
ZLIB_LEVEL = 1
#: the share of check states after a step without braking (w = 0)
CHECK_ZERO_SHARE = 0.25
_INT = {32: np.int32, 64: np.int64}
_UINT = {32: np.uint32, 64: np.uint64}
_FLOAT = {32: np.float32, 64: np.float64}


def encode_slab(slab: np.ndarray) -> bytes:
    """One V_t (float32 or float64, any shape) as deflated byte planes of its bit patterns' differences along the last axis."""
    bits = slab.dtype.itemsize * 8
    x = np.ascontiguousarray(slab).view(_INT[bits])
    d = np.diff(x, axis=-1, prepend=_INT[bits](0))  # wraps modulo 2^bits: exact both ways
    planes = np.ascontiguousarray(d.view(np.uint8).reshape(-1, bits // 8).T)
    return zlib.compress(planes.tobytes(), ZLIB_LEVEL)


def decode_slab(blob: bytes, shape: tuple[int, ...], bits: int) -> np.ndarray:
    """The float64 array that :func:`encode_slab` wrote as ``bits``-bit floats of ``shape``, read-only."""
    n = bits // 8
    planes = np.frombuffer(zlib.decompress(blob), np.uint8)
    if planes.size != n * int(np.prod(shape)):
        raise ValueError(f"a value slab holds {planes.size} bytes, not the {n * int(np.prod(shape))} of {shape}")
    planes = planes.reshape(n, -1)
    u = _UINT[bits]
    x = planes[0].astype(u)
    for k in range(1, n):
        x |= planes[k].astype(u) << u(8 * k)
    v = np.cumsum(x.view(_INT[bits]).reshape(shape), axis=-1, dtype=_INT[bits]).view(_FLOAT[bits])
    out = v.astype(np.float64)
    out.setflags(write=False)
    return out


class StepValues:
    """V_t of a policy, read step by step: ``values[t]`` is V_t (€), (n_w, n_c, n_s), made on first read and kept.

    V_T is zero; V_0 is not stored (the online decision at step t reads V_{t+1} only). The steps
    are made into one array, :attr:`full`, whose pages the system commits only as steps are
    made: the online search reads it as a solve's values, after :meth:`prepare` made V_{t+1}.

    Parameters
    ----------
    shape : tuple
        (T+1, n_w, n_c, n_s), as an SDP solve's values.
    make : callable
        ``make(t)`` -> V_t as float64, for t = 1..T−1.
    """

    def __init__(self, shape: tuple[int, ...], make):
        self.shape = tuple(int(k) for k in shape)
        self.ndim = len(self.shape)
        self.dtype = np.dtype(np.float64)
        self.full = np.empty(self.shape)
        self._make = make
        self._made = np.zeros(self.shape[0], dtype=bool)

    def __len__(self) -> int:
        return self.shape[0]

    def prepare(self, t: int) -> None:
        """Make V_t into :attr:`full`, once."""
        if self._made[t]:
            return
        T = self.shape[0] - 1
        if t == T:
            self.full[t] = 0.0
        elif 1 <= t < T:
            self.full[t] = self._make(t)
        else:
            raise IndexError(f"V_{t} is not in a policy file: it holds V_1..V_T (T = {T}), what the online decision reads")
        self._made[t] = True

    def __getitem__(self, t) -> np.ndarray:
        if isinstance(t, (bool, np.bool_)) or not isinstance(t, (int, np.integer)):
            raise TypeError(f"a policy file's values are read one step at a time, values[t]; got {t!r}")
        t = int(t) + (self.shape[0] if t < 0 else 0)
        self.prepare(t)
        v = self.full[t]
        v.setflags(write=False)
        return v

    def read_all(self) -> None:
        """Read every stored step now, so that no decision waits for one."""
        for t in range(1, self.shape[0]):
            self.prepare(t)

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        """Every step at once, V_0 NaN (not in the file)."""
        self.read_all()
        out = self.full.copy()
        out[0] = np.nan
        return out if dtype is None else out.astype(dtype)


def _check_states(policy, rng: np.random.Generator) -> np.ndarray:
    """(CHECK_STATES, 3) states (SoC kWh, PM10 µg/m³, last braking kWh) drawn over the policy's grids."""
    g = policy.result.grids
    s = rng.uniform(g.soc_kwh[0], g.soc_kwh[-1], CHECK_STATES)
    c = rng.uniform(g.pm10_ugm3[0], g.pm10_ugm3[-1], CHECK_STATES)
    w_max = float(g.w_kwh[-1]) if g.w_kwh is not None else float(np.max(policy.law.positive_values))
    w = np.where(rng.random(CHECK_STATES) < CHECK_ZERO_SHARE, 0.0, rng.uniform(0.0, w_max, CHECK_STATES))
    return np.stack([s, c, w], axis=1)


def float32_steps(policy, station) -> tuple[np.ndarray, int]:
    """Which V_t (t = 0..T) may be stored as float32, and the decisions compared.

    V_t is kept float32 when the decisions at step t − 1 with V_t rounded to float32 are
    those with V_t itself on :data:`CHECK_STATES` states drawn with :data:`CHECK_SEED`;
    entries 0 and T are False (not stored as slabs).
    """
    values = policy.result.values
    T = policy.result.n_steps

    def rounded(t):
        return np.asarray(values[t], dtype=np.float32).astype(np.float64)

    result32 = dataclasses.replace(policy.result, values=StepValues(values.shape, rounded))
    twin = type(policy)(result32, station, policy.law, n_atoms=policy.n_atoms)
    rng = np.random.default_rng(CHECK_SEED)
    ok = np.zeros(T + 1, dtype=bool)
    for t in range(1, T):
        states = _check_states(policy, rng)
        ok[t] = all(policy.decide(t - 1, s, c, w) == twin.decide(t - 1, s, c, w) for s, c, w in states)
    return ok, (T - 1) * CHECK_STATES


def encode_values(policy, station) -> tuple[dict[str, np.ndarray], dict]:
    """The file's value arrays (the slabs, their offsets, their bits) and the header's record of them."""
    values = policy.result.values
    T = policy.result.n_steps
    if np.any(values[T] != 0):
        raise ValueError("V_T must be zero: the policy file does not store it")
    progress.note(f"policy file: V_1..V_{T - 1} checked in float32 on {CHECK_STATES} states a step, then compressed")
    ok, n_checked = float32_steps(policy, station)
    blobs, bits = [], np.full(T + 1, 0, dtype=np.uint8)
    for t in range(1, T):
        bits[t] = 32 if ok[t] else 64
        slab = np.ascontiguousarray(values[t], dtype=_FLOAT[int(bits[t])])
        blob = encode_slab(slab)
        if not np.array_equal(decode_slab(blob, slab.shape, int(bits[t])), slab):  # lossless, or not written
            raise RuntimeError(f"the value slab of step {t} does not decode to itself")
        blobs.append(blob)
    offsets = np.zeros(T + 1, dtype=np.int64)  # the slab of V_t is blob[offsets[t-1]:offsets[t]], t = 1..T-1
    offsets[1:T] = np.cumsum([len(b) for b in blobs])
    offsets[T] = offsets[T - 1]
    blob = np.frombuffer(b"".join(blobs), dtype=np.uint8)
    record = {"encoding": "bit-pattern differences along SoC, byte planes, zlib", "shape": list(values.shape),
              "float32_steps": int(ok.sum()), "float64_steps": [int(t) for t in range(1, T) if not ok[t]],
              "check": {"states_per_step": CHECK_STATES, "seed": CHECK_SEED, "decisions_compared": n_checked,
                        "zero_braking_share": CHECK_ZERO_SHARE}}
    return {"values_blob": blob, "values_offsets": offsets, "values_bits": bits}, record


def decode_values(arrays: dict[str, np.ndarray], shape: tuple[int, ...]) -> StepValues:
    """The :class:`StepValues` of a file's value arrays (each step decoded when first read)."""
    blob, offsets, bits = arrays["values_blob"], arrays["values_offsets"], arrays["values_bits"]
    T = shape[0] - 1
    if offsets.shape != (T + 1,) or bits.shape != (T + 1,) or not set(np.unique(bits[1:T])) <= {32, 64}:
        raise ValueError(f"the value arrays do not describe {T - 1} slabs")
    raw = blob.tobytes()

    def make(t):
        return decode_slab(raw[int(offsets[t - 1]):int(offsets[t])], tuple(shape[1:]), int(bits[t]))

    return StepValues(shape, make)
