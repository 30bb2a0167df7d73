"""Control allocation of seed 000 §V-E (eq. 69-79) with the saturation of §V-G.

The commanded wrench ``v = (f, t)`` (body frame, N and N m) is distributed to
rotor thrusts by eq. 72, ``f_rot = B^+ v + sum_g phi_g eta_g``, where every
null vector ``eta_g`` is the indicator of a rotor group (eq. 17-18: rotors 1-4
and 5-8 of the cube; ``vehicle.null_space_groups``).  Because the groups do not
share rotors, eq. 71 splits into one scalar problem per group (eq. 76)::

    minimize_phi  J(phi) = sum_i (1 - eps) |a_i + phi|^(3/2) + eps (a_i + phi - f_rot,i)^2
    subject to    phi in Phi_hyst                      (eq. 74-75 + hysteresis)
                  P(phi) <= P(phi~*)  if possible      (eq. 78, P = sum |a_i + phi|^(3/2))

with ``a = P_g B^+ v``.  ``J`` is strictly convex, so its unconstrained minimiser
``phi~*`` is the root of the monotone derivative (eq. 77, with the sign the
extracted text lost: d|y|^(3/2)/dy = (3/2) sgn(y) |y|^(1/2))::

    J'(phi) = sum_i 1.5 (1 - eps) sgn(y_i) |y_i|^(1/2) + 2 eps (y_i - f_rot,i),  y_i = a_i + phi

which we solve by a safeguarded Newton/bisection iteration (rtsafe): Newton
converges in two or three steps because the quadratic term dominates for
eps = 0.95; the bracket keeps it safe at the kinks ``y_i = 0`` where the
paper's footnote 6 needed plain bisection.

The feasible set of one group is ``[L, U]`` without the open "holes"
``(-f_min - a_i, f_min - a_i)`` in which rotor ``i`` would spin slower than
f_min: a union of at most m + 1 intervals.  A rotor that reversed within the
last tau_hyst seconds keeps its sign, which turns into a half-line bound on
phi.  The constrained optimum of a convex function over a union of intervals
is phi~* itself when feasible, otherwise one of the two feasible points
nearest to it (left and right), so no interval list is ever built.  When the
hysteresis leaves no feasible bias, tau_hyst is shrunk: the locks of the
rotors that reversed longest ago are released first, exactly as lowering
tau_hyst toward 0 would (done per group, since the groups are independent; the
smallest tau used is reported).

Saturation (§V-G): a command that no feasible rotor thrusts generate is scaled
down along its direction.  ``saturation="paper"`` uses the paper's rule,
the largest scale for which the spread max - min of ``P_g B^+ v`` is at most
2 f_max - 4 f_min in every group (attainable by the Claim of §II-E when
f_max >= 7 f_min); ``saturation="boundary"`` finds the largest attainable
scale exactly (closed form over the sign patterns), i.e. the projection onto
the boundary of the attainable set along the command's direction.  Attainable
commands are never scaled in either mode.

Efficacy (§VI-B): the rotors produce only ``efficacy_thrust`` of the modelled
thrust and ``efficacy_torque`` of the modelled torque, so the thrust rows and
torque rows of the command are divided by them before allocating; the
reported ``wrench`` is what the rotors then produce under that model.

Geometries without the block structure: with an empty null space (the
six-rotor octahedron) ``f = B^-1 v``, scaled down until ``|f_i| <= f_max`` and
clipped up to f_min when f_min > 0; with a null space but no rotor groups, a
small SLSQP over the null-space coordinates in one sign pattern.

Extensions for reversals through the ESC's open-loop band (§III-B, §VII; all off by default, the
rate loop turns them on): ``allocate(..., open_loop=...)`` never undoes the recent reversal of a rotor
that is still in (or just out of) the band when tau_hyst would have to shrink -- the torque, then the
force of the command is scaled instead (§V-G style); ``tracking_weight`` weights eq. 70 per rotor (the
rate loop passes an uncontrolled rotor's measured thrust with a large weight, so its group's bias
carries what it cannot deliver); ``reversal_drag_margin_N`` skips an eq. 78 jump that would drag a
second rotor of the group into the band a tick later; ``no_reversal_against_held`` keeps a rotor from
reversing away from the locked direction of a held rotor of its group (two opposite locks pin the bias).

One source: eq. 72-78 with the §V-G saturation are the functions of omni_allocator._kernels, compiled by
numba when it loads and otherwise run by the interpreter (``OMNI_ALLOC_NO_NUMBA=1`` asks for that); this
class owns the state (directions of rotation, reversal times, warm starts) and the paths around them:
input checks, the open-loop hold's scaling, failed rotors.  The geometries without the block structure
have no compiled twin and are plain Python here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from omni_allocator import _kernels
from omni_model.params import ParameterError, check_value, spec, validate
from omni_model.vehicle import Vehicle

SATURATION_MODES = ("paper", "boundary")
_FLOAT64 = np.dtype(np.float64)
# Halvings of the scale when open-loop rotors or a failed one leave no bias: 1/4096 of the command,
# finer is lost in the rotors' noise.
_SCALE_HALVINGS = 12


@dataclass(frozen=True)
class AllocatorParams:
    """Tuning of the control allocation (Table IV) and its options."""

    epsilon: float = spec("weight of the short-term objective eq. 70 against the power eq. 69 (eq. 71)", "",
                          0.0, 1.0, default=0.95)
    hysteresis_s: float = spec("temporal hysteresis tau_hyst on the direction of rotation (eq. 71)", "s",
                               0.0, 60.0, default=0.75)
    efficacy_thrust: float = spec("identified thrust efficacy; thrust rows of the command are divided by it "
                                  "(§VI-B: 1 - 0.142); at least 0.5: a smaller one multiplies the command "
                                  "beyond what any rotor gives (and 1/efficacy overflows near 0)", "", 0.5, 1.0,
                                  default=1.0)
    efficacy_torque: float = spec("identified torque efficacy; torque rows of the command are divided by it "
                                  "(§VI-B: 1 - 0.195); at least 0.5 (see efficacy_thrust)", "", 0.5, 1.0,
                                  default=1.0)
    power_constraint: bool = spec("add eq. 78: prefer biases that use no more power than the unconstrained "
                                  "optimum (lets the bias jump by 2 f_min instead of wasting power)",
                                  default=True)
    saturation: str = spec("how unattainable commands are scaled: 'paper' (spread <= 2 f_max - 4 f_min, §V-G) "
                           "or 'boundary' (largest attainable scale)", default="paper")
    # The two §VII rules below are options of this core, but as ROS parameters they are declared once, by
    # the onboard loop that reports the open-loop rotors they act on (RateLoopParams.reversal_drag_margin_N,
    # RateLoopParams.no_reversal_against_held, which OnboardRateLoop copies in whenever either group
    # changes).  They carry no spec() so that no node declares them a second time as allocator.*.
    reversal_drag_margin_N: float = 0.0
    """N, in [0, 10]: when phi~* lies in a hole and one of the two nearest biases reverses a rotor while
    another rotor of the group, on the side being left, stays within this margin of its own hole (it would be
    dragged over a tick later: two rotors of one group crossing the open-loop band together), take the other
    bias; 0 is the paper's eq. 78 choice."""
    no_reversal_against_held: bool = False
    """With open-loop rotors reported (allocate(open_loop=...)): a bias that reverses a rotor of a group away
    from the direction a held rotor of the same group is locked in is replaced by the nearest feasible bias
    that keeps it, when one exists (two opposite locks pin the bias between f_min - a_i and -f_min - a_j,
    eq. 74-75 with the hysteresis, and the held lock is never released: the torque is scaled until a lock
    expires, §VII); off is the paper's eq. 76-78 choice."""

    def __post_init__(self) -> None:
        validate(self, "allocator.")
        check_value("allocator.reversal_drag_margin_N", self.reversal_drag_margin_N,
                    {"minimum": 0.0, "maximum": 10.0, "unit": "N"})
        if self.saturation not in SATURATION_MODES:
            raise ParameterError(
                f"allocator.saturation = {self.saturation!r}; allowed: {', '.join(SATURATION_MODES)}"
            )


@dataclass(slots=True)
class AllocationResult:
    """What the allocator commands and what it could deliver.

    rotor_thrust: (N,) N, signed thrust commands (eq. 72).
    rotor_speed: (N,) rad/s, signed speed commands (eq. 79).
    wrench: (6,) body [f (N); t (N m)] that these thrusts produce, efficacy included
        (equals ``scale * wrench_cmd`` up to rounding unless f_min clipping was needed).
    bias: (k,) N, null-space biases phi_g (eq. 72), one per rotor group.
    saturated: the command was not attainable and was scaled (or clipped).
    scale: factor in (0, 1] applied to the command (§V-G).
    reversal_locked: (N,) rotors whose direction of rotation was held by the hysteresis
        (a shared read-only array when none was).
    hysteresis_s: tau_hyst actually used (below the configured value only if it had to be shrunk).
    """

    rotor_thrust: np.ndarray
    rotor_speed: np.ndarray
    wrench: np.ndarray
    bias: np.ndarray
    saturated: bool
    scale: float
    reversal_locked: np.ndarray
    hysteresis_s: float


class HysteresisArrays(NamedTuple):
    """The allocator's hysteresis state as float64 arrays: its own storage, so writing them changes the state."""

    last_sign: np.ndarray        # (n,) direction of each rotor's last thrust command, +-1 (0: unknown)
    last_reversal_s: np.ndarray  # (n,) time of each rotor's last commanded reversal, s (-inf: none yet)
    warm_start: np.ndarray       # (k,) phi~* - phi_q of each group's last eq. 77 root, where the next one starts


class ControlAllocator:
    """Eq. 69-79: wrench command -> rotor thrust and speed commands, with hysteresis state.

    The state a compiled caller (omni_allocator._tick) reads and writes: :meth:`hysteresis_arrays` (the
    arrays themselves; :meth:`share_hysteresis` moves them into the caller's storage, e.g. views into its
    flat state vector), :meth:`hysteresis_scalars` / :meth:`set_hysteresis_scalars`, and
    ``hysteresis_version``, a count that changes with every change of that state made here (an allocation,
    a reset), so that a caller knows whether its own copy of the scalars is still current.
    """

    def __init__(
        self,
        vehicle: Vehicle,
        epsilon: float = 0.95,
        hysteresis_s: float = 0.75,
        efficacy_thrust: float = 1.0,
        efficacy_torque: float = 1.0,
        *,
        power_constraint: bool = True,
        saturation: str = "paper",
        reversal_drag_margin_N: float = 0.0,
        no_reversal_against_held: bool = False,
    ) -> None:
        self.vehicle = vehicle
        self._n = vehicle.rotor_count
        self._shape = (self._n,)
        # Shared by every result without locks; read-only so that no caller can change it.
        self._no_locks = np.zeros(self._n, dtype=bool)
        self._no_locks.setflags(write=False)
        self._b = np.array(vehicle.wrench_map, dtype=float)
        self._pinv = np.array(vehicle.wrench_map_pinv, dtype=float)
        groups = vehicle.null_space_groups
        self._groups: list[list[int]] | None = [list(g) for g in groups] if groups is not None else None
        self._null_dim = self._n - 6
        self._f_min = float(vehicle.rotor.f_min_N)
        self._f_max = float(vehicle.rotor.f_max_N)
        self._inv_cf = 1.0 / float(vehicle.rotor.thrust_coefficient)
        self.params = AllocatorParams(epsilon, hysteresis_s, efficacy_thrust, efficacy_torque,
                                      power_constraint, saturation, reversal_drag_margin_N,
                                      no_reversal_against_held)
        # Eq. 72-78 for the rotor groups: omni_allocator._kernels.allocate_groups, compiled when numba loads
        # (load() replaces the module's functions by the compiled ones), else the same function uncompiled.
        # The groups as a (k, m) array, a shorter group padded with -1.
        self._kernel_groups = None
        self._kernel = None
        if self._groups is not None:
            width = max(len(g) for g in self._groups)
            self._kernel_groups = np.array([g + [-1] * (width - len(g)) for g in self._groups], dtype=np.int64)
            _kernels.load()
            self._kernel = _kernels.allocate_groups
        self._lock_sign_arr = self._lock_rev_arr = None
        self._no_signs = np.zeros(self._n)
        self._no_hard = np.zeros(self._n, dtype=bool)
        self._configure()
        self._share(HysteresisArrays(np.zeros(self._n), np.zeros(self._n), np.zeros(len(self._groups or ()))))
        self.hysteresis_version = 0
        self._signs: list[float] = []     # _remember_directions' copy of last_sign (valid at its version)
        self._signs_version = -1
        self.reset()

    # -- configuration and state -------------------------------------------
    def set_params(self, params: AllocatorParams) -> None:
        """Replace the tuning; the hysteresis state is kept."""
        if not isinstance(params, AllocatorParams):
            raise ValueError(f"params must be an AllocatorParams, got {type(params).__name__}")
        self.params = params
        self._configure()
        self._lock_stale = True

    def _configure(self) -> None:
        p = self.params
        self._eps = float(p.epsilon)
        self._c_pow = 1.5 * (1.0 - self._eps)    # coefficient of sgn(y)|y|^1/2 in eq. 77
        self._c_quad = 2.0 * self._eps            # coefficient of (y - f_rot) in eq. 77
        self._tau = float(p.hysteresis_s)
        efficacy = np.array([p.efficacy_thrust] * 3 + [p.efficacy_torque] * 3)
        # v_alloc = v / e row-wise, so a = B^+ diag(1/e) v; achieved = diag(e) B f.
        self._pinv_eff = self._pinv / efficacy[None, :]
        self._b_eff = self._b * efficacy[:, None]
        self._power = bool(p.power_constraint)
        self._drag_margin = float(p.reversal_drag_margin_N)
        self._spare_held = bool(p.no_reversal_against_held)
        f_min, f_max = self._f_min, self._f_max
        # The paper's saturation rule needs the Claim of §II-E (f_max >= 7 f_min); else the exact boundary.
        paper_rule = p.saturation == "paper" and f_max >= 7.0 * f_min
        # Spread below which a group is feasible without checking (§II-E): all one
        # sign if spread <= f_max - f_min; the Claim gives 2 f_max - 4 f_min when f_max >= 7 f_min.
        spread_ok = max(f_max - f_min, 2.0 * f_max - 4.0 * f_min if f_max >= 7.0 * f_min else 0.0)
        constants = np.zeros(_kernels.C_SIZE)
        constants[_kernels.C_F_MIN] = f_min
        constants[_kernels.C_F_MAX] = f_max
        constants[_kernels.C_C_POW] = self._c_pow
        constants[_kernels.C_C_QUAD] = self._c_quad
        constants[_kernels.C_TAU] = self._tau
        constants[_kernels.C_EPS] = self._eps
        constants[_kernels.C_SPREAD_OK] = spread_ok
        constants[_kernels.C_SPREAD_PAPER] = 2.0 * f_max - 4.0 * f_min
        constants[_kernels.C_POWER] = 1.0 if self._power else 0.0
        constants[_kernels.C_MARGIN] = self._drag_margin
        constants[_kernels.C_INV_CF] = self._inv_cf
        constants[_kernels.C_SPARE] = 1.0 if self._spare_held else 0.0
        constants[_kernels.C_BOUNDARY] = 0.0 if paper_rule else 1.0
        self._kernel_constants = constants

    def reset(self) -> None:
        """Forget the directions of rotation and reversal times."""
        # In place: the arrays may be a compiled caller's storage (share_hysteresis).
        self._last_sign.fill(0.0)
        self._last_reversal.fill(-math.inf)
        self._offsets.fill(0.0)
        self._last_t = -math.inf
        self._latest_reversal = -math.inf             # latest entry of _last_reversal
        self._signs_known = False
        self.hysteresis_version += 1
        self._lock_cache: list[list[tuple[int, float, float]]] = []
        self._lock_sign_arr = self._lock_rev_arr = None
        self._lock_cache_until = -math.inf
        self._lock_stale = True

    # -- the hysteresis state for compiled callers -----------------------------
    def hysteresis_arrays(self) -> HysteresisArrays:
        """The directions of rotation, reversal times and warm starts: the arrays the allocator keeps them in."""
        return self._arrays

    def share_hysteresis(self, arrays: HysteresisArrays) -> None:
        """Keep the hysteresis arrays in ``arrays`` from now on (float64, shapes as :meth:`hysteresis_arrays`;
        e.g. views into a compiled tick's state vector, which then needs no copies): the current values are
        copied into them first."""
        current = self._arrays
        for name, new, old in zip(HysteresisArrays._fields, arrays, current):
            if type(new) is not np.ndarray or new.dtype != np.float64 or new.shape != old.shape:
                raise ValueError(f"{name} must be a float64 array of shape {old.shape}, got {new!r}")
            new[...] = old
        self._share(arrays)
        self.hysteresis_version += 1

    def _share(self, arrays: HysteresisArrays) -> None:
        self._arrays = arrays
        self._last_sign, self._last_reversal, self._offsets = arrays

    def hysteresis_scalars(self) -> tuple[float, float, bool]:
        """(time of the last allocation s, latest reversal time s, directions of rotation known)."""
        return self._last_t, self._latest_reversal, self._signs_known

    def set_hysteresis_scalars(self, last_t: float, latest_reversal: float, signs_known: bool) -> None:
        """Set what :meth:`hysteresis_scalars` returns, after a compiled caller allocated with the arrays (eq.
        71's locks are then rebuilt from them)."""
        self._last_t = float(last_t)
        self._latest_reversal = float(latest_reversal)
        self._signs_known = bool(signs_known)
        self._lock_stale = True
        self.hysteresis_version += 1

    def _init_signs(self, f_rot: list[float]) -> None:
        """First call after reset: the directions of rotation are those of the current thrusts."""
        self._last_sign[:] = [1.0 if f > 0.0 else (-1.0 if f < 0.0 else 0.0) for f in f_rot]
        self._signs_known = True
        self.hysteresis_version += 1

    @property
    def rotor_groups(self) -> list[list[int]] | None:
        return None if self._groups is None else [list(g) for g in self._groups]

    # -- input checks -------------------------------------------------------
    @staticmethod
    def _array(value: Any, size: int, name: str) -> np.ndarray:
        """``value`` as a float array of shape (size,); ValueError naming ``name`` otherwise."""
        if type(value) is not np.ndarray or value.dtype != np.float64:
            try:
                value = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a finite array of shape ({size},), got {value!r}") from None
        if value.shape != (size,):
            raise ValueError(f"{name} must be a finite array of shape ({size},), got shape {value.shape}")
        return value

    @staticmethod
    def _check_finite(values: list[float], name: str, size: int) -> None:
        total = sum(values)
        # inf - inf and nan - nan are nan: one comparison covers every element in the common case
        # (a sum that overflows is checked element by element).
        if not total - total == 0.0 and not all(math.isfinite(x) for x in values):
            raise ValueError(f"{name} must be a finite array of shape ({size},), got {values}")

    # -- the allocation -----------------------------------------------------
    def allocate(self, wrench_cmd: Any, rotor_thrust: Any, t: float, open_loop: Any = None,
                 tracking_weight: Any = None, dropped_thrust: Any = None) -> AllocationResult:
        """Allocate ``wrench_cmd`` (6,) body [f N; t N m] given the current ``rotor_thrust`` (N,) N at time ``t`` s.

        ``open_loop``: optional (N,) bools, the rotors the ESC is commutating open loop now (§III-B: below
        min_closed_loop_speed, in the middle of a reversal; the rate loop knows them from the measured
        speeds).  The hysteresis lock of such a rotor is never released when tau_hyst has to be shrunk:
        undoing a reversal that is still crossing the open-loop band only prolongs the time the rotor
        is uncontrolled (§VII).  If no bias keeps those rotors' directions, the torque of the command is
        scaled down (§V-G style, along its direction) until one does, then the force; ``saturated`` reports
        it.  None (the default) is the paper's allocator.

        ``tracking_weight``: optional (N,) positive weights w_i of eq. 70's terms, eps w_i (f_i - f_rot,i)^2
        (None: all 1, the paper's).  The rate loop passes the measured thrust of a rotor it cannot
        control as its ``rotor_thrust`` with a large weight: the group's bias then keeps that rotor's
        command near what it produces and the group's other rotors carry the rest of the wrench (the
        null space, eq. 72, moves thrust within a group without changing the wrench): §VII's
        "allocate only to the controllable rotors" inside eq. 71.

        ``dropped_thrust``: optional (N,) array, NaN for a healthy rotor and, for a rotor that has failed, the
        thrust it is counted at (N, modelled, e.g. its measured thrust): the allocation then uses the
        remaining rotors only (:meth:`_allocate_dropped`).  None, or all NaN, is the nominal allocation.
        """
        # Fast path for float64 arrays of the right shape; anything else goes through the full check.
        w = wrench_cmd
        if type(w) is not np.ndarray or w.dtype is not _FLOAT64 or w.shape != (6,):
            w = self._array(w, 6, "wrench_cmd")
        f_arr = rotor_thrust
        if type(f_arr) is not np.ndarray or f_arr.dtype is not _FLOAT64 or f_arr.shape != self._shape:
            f_arr = self._array(f_arr, self._n, "rotor_thrust")
        if dropped_thrust is not None:
            dropped = self._array(dropped_thrust, self._n, "dropped_thrust")
            if not np.all(np.isnan(dropped)):
                return self._allocate_dropped(w, f_arr, t, dropped, tracking_weight)
        if self._kernel is not None and self._signs_known and type(t) is float and t - t == 0.0 \
                and t >= self._last_t:
            # The kernel checks that B^+ v and the thrusts are finite itself; when they are not (None) the
            # checks below run and name the bad argument.
            result = self._allocate_groups(w, self._pinv_eff @ w, f_arr, t, open_loop, tracking_weight)
            if result is not None:
                return result
        f_rot = f_arr.tolist()
        total = sum(f_rot)
        if not total - total == 0.0:
            self._check_finite(f_rot, "rotor_thrust", self._n)
        if type(t) is not float:
            try:
                t = float(t)
            except (TypeError, ValueError):
                raise ValueError(f"t must be a finite time in s, got {t!r}") from None
        if not t - t == 0.0:
            raise ValueError(f"t must be a finite time in s, got {t}")
        if t < self._last_t:
            raise ValueError(
                f"t = {t} s is before the previous call ({self._last_t} s); allowed: t >= {self._last_t} s "
                "(call reset() after a restart)"
            )
        a_arr = self._pinv_eff @ w
        a = a_arr.tolist()   # eq. 72-73: f^ = B^+ v (efficacy-compensated)
        total = sum(a)
        if not total - total == 0.0:
            # A non-finite command makes B^+ v non-finite; name the argument.
            self._check_finite(w.tolist(), "wrench_cmd", 6)
        if not self._signs_known:
            self._init_signs(f_rot)
        if self._groups is not None:
            result = self._allocate_groups(w, a_arr, f_arr, t, open_loop, tracking_weight)
            if result is None:
                # B^+ v finite in sum but not entry by entry (an overflow): the command is the cause.
                raise ValueError(f"wrench_cmd must be a finite array of shape (6,), got {w.tolist()}")
            return result
        if self._null_dim == 0:
            return self._list_result(*self._allocate_square(a, t), t)
        return self._list_result(*self._allocate_general(a, f_rot, t), t)

    def _list_result(self, thrust: list[float], bias: list[float], saturated: bool, scale: float,
                     locked: list[bool] | None, tau_used: float, t: float) -> AllocationResult:
        """The AllocationResult of thrusts given as a list (the paths without rotor groups); the chosen
        thrusts' directions are recorded."""
        self._remember_directions(thrust, t)
        inv_cf = self._inv_cf
        sqrt = math.sqrt
        copysign = math.copysign
        thrust_array = np.array(thrust)
        return AllocationResult(
            thrust_array,
            np.array([copysign(sqrt(abs(f) * inv_cf), f) for f in thrust]),   # eq. 79
            self._b_eff @ thrust_array,
            np.array(bias),
            saturated,
            scale,
            np.array(locked, dtype=bool) if locked is not None else self._no_locks,
            tau_used,
        )

    def _allocate_groups(self, w: np.ndarray, a_arr: np.ndarray, f_arr: np.ndarray, t: float, open_loop,
                         tracking_weight=None) -> AllocationResult | None:
        """Eq. 72-79 over the rotor groups through the kernel, ``a_arr`` = B^+ v (eq. 73); None (nothing changed)
        when B^+ v or the thrusts are not finite.  When open-loop rotors leave a group without a bias, the
        command is scaled (:meth:`_allocate_held`)."""
        hard = open_loop is not None and True in open_loop
        if tracking_weight is None:
            weights = self._no_signs
        else:
            weights = np.array([float(x) for x in tracking_weight])
            if weights.shape != self._shape:
                raise ValueError(f"tracking_weight must have shape ({self._n},), got shape {weights.shape}")
        if t >= self._lock_cache_until or self._lock_stale:
            self._group_locks(t)
        if self._lock_sign_arr is None:
            self._build_lock_arrays()
        hard_arr = np.array(open_loop, dtype=bool) if hard else self._no_hard
        last_sign = self._last_sign if self._drag_margin > 0.0 or self._spare_held else self._no_signs
        status, out, values, locked = self._run_kernel(a_arr, f_arr, t, last_sign, hard_arr, hard, weights,
                                                       tracking_weight is not None)
        if status == _kernels.NOT_FINITE:
            return None
        if status == _kernels.GIVE_UP:
            return self._allocate_held(w, f_arr, t, hard_arr, weights, tracking_weight is not None)
        return self._result(out, values, locked, t)

    def _run_kernel(self, a_arr: np.ndarray, f_arr: np.ndarray, t: float, last_sign: np.ndarray,
                    hard_arr: np.ndarray, hard: bool, weights: np.ndarray, use_weights: bool,
                    clip_held: bool = False) -> tuple[int, np.ndarray, list[float], np.ndarray]:
        """One call of the kernel from the current state: (status, out, out as a list, locked); the warm
        starts it leaves are kept (those of the groups it solved, also when it gives up)."""
        n = self._n
        k = len(self._offsets)
        out = np.empty(2 * n + 2 * k + 4)
        locked = np.empty(n, dtype=bool)
        # The kernel only reads the warm starts and directions; the new warm starts come back in ``out``.
        args = (a_arr, f_arr, self._kernel_groups, self._lock_sign_arr, self._lock_rev_arr, self._offsets,
                last_sign, hard_arr, hard, weights, use_weights, t, self._kernel_constants, out, locked)
        # clip_held left out unless set: the common call takes the kernel's default (one argument less to type)
        status = self._kernel(*args, True) if clip_held else self._kernel(*args)
        values = out.tolist()
        if status != _kernels.NOT_FINITE:
            self._offsets[:] = out[2 * n + k:2 * n + 2 * k]
        return status, out, values, locked

    def _result(self, out: np.ndarray, values: list[float], locked: np.ndarray, t: float,
                saturated: bool | None = None, scale: float | None = None) -> AllocationResult:
        """The AllocationResult of a kernel's ``out`` (``values`` the same as a list; layout:
        omni_allocator._kernels) and ``locked``; the chosen thrusts' directions are recorded.
        ``saturated``/``scale`` replace the kernel's when given."""
        n = self._n
        k = len(self._offsets)
        tail = values[2 * n + 2 * k:]
        thrust_array = out[:n]
        self._remember_directions(values[:n], t)
        return AllocationResult(
            thrust_array,
            out[n:2 * n],
            self._b_eff @ thrust_array,
            out[2 * n:2 * n + k],
            tail[0] != 0.0 if saturated is None else saturated,
            tail[1] if scale is None else scale,
            locked if tail[3] != 0.0 else self._no_locks,
            tail[2],
        )

    def _allocate_held(self, w: np.ndarray, f_arr: np.ndarray, t: float, hard_arr: np.ndarray,
                       weights: np.ndarray, use_weights: bool) -> AllocationResult:
        """Open-loop rotors left some group without a bias: the largest torque scale s (then force scale)
        for which every group has one, by bisection (the kernel on the scaled B^+ v); at s = 0 of both, the
        clipped allocation.  The result reports ``scale`` = the smaller of the two factors."""
        pinv = self._pinv_eff
        a_force = pinv[:, :3] @ w[:3]
        a_torque = pinv[:, 3:] @ w[3:]
        last_sign = self._last_sign          # the attempts do not record directions: the same in all of them

        def attempt(s_torque: float, s_force: float):
            status, out, values, locked = self._run_kernel(s_force * a_force + s_torque * a_torque, f_arr, t,
                                                           last_sign, hard_arr, True, weights, use_weights)
            return (out, values, locked) if status == _kernels.OK else None

        best = attempt(0.0, 1.0)
        force = best is not None
        if best is None:
            best = attempt(0.0, 0.0)
            if best is None:
                # Not even hovering in place keeps them: clip (no reversal of an open-loop rotor).
                _, out, values, locked = self._run_kernel(a_force + a_torque, f_arr, t, last_sign, hard_arr, True,
                                                          weights, use_weights, clip_held=True)
                return self._result(out, values, locked, t, saturated=True)
        lo_s, hi_s = 0.0, 1.0
        for _ in range(_SCALE_HALVINGS):
            mid = 0.5 * (lo_s + hi_s)
            candidate = attempt(mid, 1.0) if force else attempt(0.0, mid)
            if candidate is not None:
                lo_s, best = mid, candidate
            else:
                hi_s = mid
        out, values, locked = best
        scale = values[2 * self._n + 2 * len(self._offsets) + 1]
        return self._result(out, values, locked, t, saturated=True, scale=min(scale, lo_s))

    def _remember_directions(self, thrust: list[float], t: float) -> None:
        """Record the directions of rotation of the chosen ``thrust``; a sign change is a reversal at ``t``
        (the start of its tau_hyst lock).  A rotor at exactly zero thrust (f_min = 0) keeps its direction."""
        signs = [1.0 if f > 0.0 else -1.0 for f in thrust]
        last = self._sign_list()
        if signs != last:
            last_sign = self._last_sign
            kept = False
            for i, (s, f) in enumerate(zip(signs, thrust)):
                if f == 0.0:
                    kept = True
                    continue
                if s != last[i]:
                    if last[i] != 0.0:
                        self._last_reversal[i] = t
                        self._latest_reversal = t
                        self._lock_stale = True
                    last_sign[i] = s
            last = last_sign.tolist() if kept else signs
        self._last_t = t
        self.hysteresis_version += 1
        self._signs = last
        self._signs_version = self.hysteresis_version

    def _sign_list(self) -> list[float]:
        """The directions as a list: the one _remember_directions left while nothing else changed the state
        (the version says so), else read from the array.  Comparing two lists of the same float objects is
        cheaper than reading the array on every call."""
        return self._signs if self._signs_version == self.hysteresis_version else self._last_sign.tolist()

    def _build_lock_arrays(self) -> None:
        """The lock cache as (k, m) arrays for the kernel: sign (0: no lock) and reversal time."""
        k, m = self._kernel_groups.shape
        sign = np.zeros((k, m))
        rev = np.zeros((k, m))
        for g, entries in enumerate(self._lock_cache):
            for pos, s, reversal in entries:
                sign[g, pos] = s
                rev[g, pos] = reversal
        self._lock_sign_arr = sign
        self._lock_rev_arr = rev

    def _locks(self, t: float) -> list[tuple[float, float] | None] | None:
        """Per rotor: (required sign, age of its last reversal in s) if it reversed within tau_hyst; None if none did."""
        tau = self._tau
        if not t - self._latest_reversal < tau:
            return None
        return [
            (sign, t - reversal) if t - reversal < tau and sign != 0.0 else None
            for sign, reversal in zip(self._last_sign.tolist(), self._last_reversal.tolist())
        ]

    def _group_locks(self, t: float) -> list[list[tuple[int, float, float]]]:
        """Per group, the rotors that reversed within tau_hyst: (position in group, sign, reversal time).

        Cached: it changes only when a rotor reverses (commit marks it stale) or a lock expires.
        """
        if t < self._lock_cache_until and not self._lock_stale:
            return self._lock_cache
        tau = self._tau
        until = math.inf
        cache = []
        last_sign = self._sign_list()
        last_reversal = self._last_reversal.tolist()
        for g in self._groups or ():
            entries = []
            for pos, i in enumerate(g):
                reversal = last_reversal[i]
                if t - reversal < tau and last_sign[i] != 0.0:
                    entries.append((pos, last_sign[i], reversal))
                    # Recompute a little before the expiry so the test above decides it.
                    until = min(until, reversal + tau - 1e-9)
            cache.append(entries)
        self._lock_cache = cache
        self._lock_sign_arr = None    # rebuilt from the cache by the kernel path when needed
        self._lock_cache_until = until
        self._lock_stale = False
        return cache

    # -- no null space (six rotors) -----------------------------------------
    def _allocate_square(self, a: list[float], t: float):
        """Empty null space: f = B^-1 v, scaled until |f_i| <= f_max, then clipped up to f_min."""
        f_min, f_max = self._f_min, self._f_max
        last_sign = self._last_sign.tolist()
        last_reversal = self._last_reversal.tolist()
        largest = max(abs(x) for x in a)
        scale = 1.0
        saturated = False
        if largest > f_max:
            scale = f_max / largest
            saturated = True
            a = [scale * x for x in a]
        thrust = []
        for i, x in enumerate(a):
            if abs(x) < f_min:
                saturated = True
                x = _kernels._clip_magnitude(x, f_min, f_max, last_sign[i])
            thrust.append(x)
        tau_used = self._tau
        locked = [False] * self._n
        # No freedom to honour the hysteresis: report the tau_hyst that the result respects.
        for i, f in enumerate(thrust):
            sign = last_sign[i]
            age = t - last_reversal[i]
            if sign != 0.0 and age < self._tau and f * sign < 0.0:
                tau_used = min(tau_used, age)
        return thrust, [], saturated, scale, locked, tau_used

    # -- null space without rotor groups -------------------------------------
    def _allocate_line(self, a0: np.ndarray, direction: np.ndarray, fr: np.ndarray, active: list) -> float | None:
        """One-dimensional null space f = a0 + z n: exact optimum of eq. 71 over the feasible z.

        The feasible z form a union of intervals whose ends are the breakpoints (+-f_min - a_i)/n_i,
        (+-f_max - a_i)/n_i; J is convex in z and J'(z) = sum n_i (1.5 (1-eps) sgn(y_i)|y_i|^1/2 +
        2 eps (y_i - f_rot,i)) is monotone, so each interval is solved by bisection on J'.
        """
        f_min, f_max, eps = self._f_min, self._f_max, self._eps
        a = a0.tolist()
        n = direction.tolist()
        f_rot = fr.tolist()
        required = [lock[0] if lock is not None else 0.0 for lock in active]
        points = []
        for ai, ni in zip(a, n):
            if abs(ni) > 1e-12:
                points += [(f_min - ai) / ni, (f_max - ai) / ni, (-f_min - ai) / ni, (-f_max - ai) / ni]
        points = sorted(points)

        def feasible(z: float) -> bool:
            for ai, ni, r in zip(a, n, required):
                y = ai + ni * z
                if not (f_min - 1e-12 <= abs(y) <= f_max + 1e-12) or (r != 0.0 and y * r < 0.0):
                    return False
            return True

        def slope(z: float) -> float:
            total = 0.0
            for ai, ni, fi in zip(a, n, f_rot):
                y = ai + ni * z
                total += ni * (1.5 * (1.0 - eps) * math.copysign(math.sqrt(abs(y)), y) + 2.0 * eps * (y - fi))
            return total

        intervals = []
        for lo, hi in zip(points, points[1:]):
            if hi > lo and feasible(0.5 * (lo + hi)):
                if intervals and abs(intervals[-1][1] - lo) < 1e-12:
                    intervals[-1] = (intervals[-1][0], hi)
                else:
                    intervals.append((lo, hi))
        intervals += [(p, p) for p in points if feasible(p) and not any(l <= p <= h for l, h in intervals)]
        best, best_cost = None, math.inf
        for lo, hi in intervals:
            if slope(lo) >= 0.0:
                z = lo
            elif slope(hi) <= 0.0:
                z = hi
            else:
                l, h = lo, hi
                while h - l > 1e-13 * max(1.0, abs(l)):
                    m = 0.5 * (l + h)
                    if slope(m) < 0.0:
                        l = m
                    else:
                        h = m
                    if m in (l, h) and h - l <= 1e-13:
                        break
                z = 0.5 * (l + h)
            f = a0 + direction * z
            c = float(np.sum((1.0 - eps) * np.abs(f) ** 1.5 + eps * (f - fr) ** 2))
            if c < best_cost:
                best, best_cost = z, c
        return best

    def _allocate_general(self, a: list[float], f_rot: list[float], t: float):
        """Null space without rotor groups: eq. 71 in the null-space coordinates z, f = B^+ v + N z.

        The feasible set is a union of convex polytopes, one per sign pattern.  With dim z = 1 it is
        solved exactly (:meth:`_allocate_line`).  Otherwise patterns are found by sampling z (a grid
        for dim z = 2, random points beyond) and SLSQP solves the convex problem of the three
        cheapest sampled patterns (a heuristic: a polytope thinner than the sampling can be missed).
        Eq. 78 is not applied here.  Milliseconds per call, not the
        microseconds of the block-structured path: a fallback for unusual geometries.
        """
        from scipy.optimize import minimize  # only geometries without the block structure need scipy

        f_min, f_max, eps = self._f_min, self._f_max, self._eps
        basis = np.array(self.vehicle.null_space)
        k = basis.shape[1]
        a0 = np.array(a)
        fr = np.array(f_rot)
        locks = self._locks(t) or [None] * self._n
        radius = 2.0 * f_max * math.sqrt(self._n)
        z_track = basis.T @ (fr - a0)
        if k <= 2:
            axis = np.linspace(-radius, radius, 81 if k == 1 else 61)
            grid = np.stack([g.ravel() for g in np.meshgrid(*([axis] * k), indexing="ij")])
        else:
            grid = np.random.default_rng(0).uniform(-radius, radius, (k, 4000))
        samples = np.hstack([grid, z_track[:, None], np.zeros((k, 1))])
        thrusts = a0[:, None] + basis @ samples
        magnitude = np.abs(thrusts)
        costs = np.sum((1.0 - eps) * magnitude ** 1.5 + eps * (thrusts - fr[:, None]) ** 2, axis=0)
        in_box = np.all(magnitude <= f_max, axis=0)
        tau_used = self._tau
        active = list(locks)
        while True:
            required = np.array([lock[0] if lock is not None else 0.0 for lock in active])
            ok = in_box & np.all(magnitude >= f_min, axis=0)
            ok &= np.all((required[:, None] == 0.0) | (np.sign(thrusts) == required[:, None]), axis=0)
            ages = [lock[1] for lock in active if lock is not None]
            z_line = self._allocate_line(a0, basis[:, 0], fr, active) if k == 1 else None
            if (z_line is not None if k == 1 else ok.any()) or not ages:
                break
            tau_used = max(ages)   # shrink tau_hyst, releasing the oldest reversal (§V-E)
            active = [lock if (lock is not None and lock[1] < tau_used) else None for lock in active]

        def cost(z: np.ndarray) -> float:
            f = a0 + basis @ z
            return float(np.sum((1.0 - eps) * np.abs(f) ** 1.5 + eps * (f - fr) ** 2))

        scale = 1.0
        saturated = False
        best, best_cost = None, math.inf
        patterns: list[tuple] = []
        if k == 1:
            if z_line is not None:
                best, best_cost = np.array([z_line]), 0.0
            ok = np.zeros_like(ok)       # exact: no sampled patterns needed
        for index in np.flatnonzero(ok)[np.argsort(costs[ok])]:
            pattern = tuple(np.where(thrusts[:, index] >= 0.0, 1.0, -1.0))
            if pattern not in patterns:
                patterns.append(pattern)
                if len(patterns) == 3:
                    break
            if best is None or costs[index] < best_cost:
                best, best_cost = samples[:, index], float(costs[index])
        for pattern in patterns:
            signs = np.array(pattern)
            constraints = [
                {"type": "ineq", "fun": lambda z, s=signs: s * (a0 + basis @ z) - f_min,
                 "jac": lambda z, s=signs: s[:, None] * basis},
                {"type": "ineq", "fun": lambda z, s=signs: f_max - s * (a0 + basis @ z),
                 "jac": lambda z, s=signs: -s[:, None] * basis},
            ]
            start = samples[:, np.flatnonzero(ok)[np.argmin(np.where(
                np.all(np.sign(thrusts[:, ok]) == signs[:, None], axis=0), costs[ok], np.inf))]]
            solution = minimize(cost, start, method="SLSQP", constraints=constraints,
                                options={"ftol": 1e-14, "maxiter": 200})
            f = a0 + basis @ solution.x
            if np.all(signs * f >= f_min - 1e-9) and np.all(signs * f <= f_max + 1e-9):
                c = cost(solution.x)
                if c < best_cost:
                    best, best_cost = solution.x, c
        if best is None:
            # Nothing feasible found: least-norm thrusts, scaled into f_max and clipped up to f_min.
            largest = float(np.max(np.abs(a0)))
            if largest > f_max:
                scale = f_max / largest
            f = a0 * scale
            saturated = True
            z = np.zeros(k)
        else:
            z = best
            f = a0 + basis @ z
        last_sign = self._last_sign.tolist()
        thrust = [_kernels._clip_magnitude(x, f_min, f_max, last_sign[i]) for i, x in enumerate(f.tolist())]
        locked = [lock is not None for lock in active]
        return thrust, z.tolist(), saturated, scale, locked, tau_used

    # -- failed rotors: the allocation of the remaining ones ----------------------
    def _allocate_dropped(self, w: np.ndarray, f_arr: np.ndarray, t: float, dropped: np.ndarray,
                          tracking_weight: Any = None) -> AllocationResult:
        """Eq. 72-78 over the rotors left when some have failed (``dropped``: their counted thrust p_k, N).

        With the cube's null vectors eq. 17-18 (one per rotor group), the thrusts that produce v with rotor k
        at p_k are ``f = B^+ v + sum_g phi_g eta_g`` with ``a_k + phi_g(k) = p_k``: the failed rotor's group
        loses its bias (phi = p_k - a_k, the remaining 7-rotor map has the 1-D null space of the other
        group), the other groups keep theirs and choose it power-optimally with the hysteresis through the
        kernel's group solve (eq. 76-78, tau_hyst shrunk only when nothing else is feasible).

        Saturation (§V-G): when the pinned group's thrusts ``p_k + a_i - a_k`` leave f_max or a free group has
        no feasible bias, the torque of the command is scaled down (by bisection) until they do not: losing
        thrust to a lost rotor drops the vehicle, losing some torque slows its rotation.  If the force alone is
        unattainable (the attitude has left the region where the pinned rotors hold it: a pinned rotor beyond
        f_max at zero torque), the whole command is scaled along its direction (§V-G), its torque with it: that
        torque is what turns the vehicle back to where the force is attainable; the force scaled alone, with no
        torque, let the attitude run away (figure8, profile paper, RMSE after a stop at 5 s of rotor 4: 71 ->
        48 mm, attitude error 34 -> 44 deg in 0.09 s with no torque; at 6 s rotor 1 3.3 m -> 12 mm, rotor 5
        3.6 m -> 0.12 m; rotor 5 at 5 s 18.1 -> 19.4 mm).  A pinned
        rotor that the command takes inside its f_min hole is clipped to f_min in its last direction (a wrench
        error of at most f_min per rotor, reported as saturated): its group has no bias to avoid the hole.
        Two failed rotors in one group (the map loses rank): the group's bias is the least-squares fit
        of their pinned values, and the wrench error is reported through ``wrench`` and ``saturated``.

        A failed rotor's ``rotor_thrust`` entry is the thrust it is counted at, its ``rotor_speed`` command
        0 (motor off: a rotor that does not follow its commands is not driven).  The pinning and this
        saturation are plain Python (a path taken only after a failure); eq. 74-78 of the free groups are the
        kernel's functions (``_phi_nonempty``; ``_root`` and ``_solve_group`` through :meth:`_group_root`
        and :meth:`_group_solve`).
        """
        if self._groups is None:
            raise ValueError("dropped_thrust needs a geometry with rotor groups (null vectors eq. 17-18)")
        f_min, f_max = self._f_min, self._f_max
        t = float(t)
        if not t - t == 0.0 or t < self._last_t:
            raise ValueError(f"t = {t} s; allowed: a finite time >= {self._last_t} s")
        f_rot = f_arr.tolist()
        self._check_finite(f_rot, "rotor_thrust", self._n)
        a = (self._pinv_eff @ w).tolist()
        self._check_finite(a, "wrench_cmd", 6)
        if not self._signs_known:
            self._init_signs(f_rot)
        failed = [not math.isnan(x) for x in dropped.tolist()]
        pinned_value = [min(max(x, -f_max), f_max) if ok else 0.0 for x, ok in zip(dropped.tolist(), failed)]
        weights = None if tracking_weight is None else [float(x) for x in tracking_weight]
        pins: list[tuple[list[int], list[int]]] = []   # per group: (failed members, healthy members)
        for group in self._groups:
            pins.append(([i for i in group if failed[i]], [i for i in group if not failed[i]]))

        def attainable(values: list[float]) -> bool:
            """f_max for the pinned groups' remaining rotors, a feasible bias in every free group (eq. 74-75)."""
            for group, (lost, healthy) in zip(self._groups, pins):
                if lost:
                    phi = sum(pinned_value[k] - values[k] for k in lost) / len(lost)
                    if any(abs(values[i] + phi) > f_max for i in healthy):
                        return False
                elif not _kernels._phi_nonempty(np.array([values[i] for i in group]), f_min, f_max):
                    return False
            return True

        # Saturation (§V-G): the torque is scaled first; if even the force alone is not attainable, the whole
        # command along its direction (docstring); 12 halvings, 1/4096 of the command.
        scale = 1.0
        if not attainable(a):
            pinv = self._pinv_eff
            a_force = (pinv[:, :3] @ w[:3]).tolist()
            a_torque = (pinv[:, 3:] @ w[3:]).tolist()
            torque_first = attainable(a_force)
            lo_s, hi_s = 0.0, 1.0
            for _ in range(_SCALE_HALVINGS):
                mid = 0.5 * (lo_s + hi_s)
                trial = [x + mid * y for x, y in zip(a_force, a_torque)] if torque_first else [mid * x for x in a]
                if attainable(trial):
                    lo_s = mid
                else:
                    hi_s = mid
            scale = lo_s
            a = [x + lo_s * y for x, y in zip(a_force, a_torque)] if torque_first else [lo_s * x for x in a]
        saturated = scale < 1.0
        group_locks = self._group_locks(t)
        thrust = [0.0] * self._n
        speed_mask = [1.0] * self._n
        bias: list[float] = []
        locked_out = [False] * self._n
        tau_used = self._tau
        last_sign = self._last_sign.tolist()
        for k, (group, (lost, healthy)) in enumerate(zip(self._groups, pins)):
            values = [a[i] for i in group]
            locks = group_locks[k]
            if lost:
                phi = sum(pinned_value[i] - a[i] for i in lost) / len(lost)
                for i in lost:
                    thrust[i] = pinned_value[i]
                    speed_mask[i] = 0.0
                for i in healthy:
                    y = a[i] + phi
                    if -f_min < y < f_min:
                        y = (last_sign[i] or 1.0) * f_min
                        saturated = True
                    thrust[i] = y
                for pos, sign, reversal in locks:
                    i = group[pos]
                    if failed[i]:
                        continue
                    if thrust[i] * sign < 0.0:
                        tau_used = min(tau_used, t - reversal)   # no bias to keep it: the lock is released
                    else:
                        locked_out[i] = True
                if len(lost) > 1:
                    residual = max(abs(pinned_value[i] - a[i] - phi) for i in lost)
                    saturated = saturated or residual > 1e-9
                bias.append(phi)
                continue
            frg = [f_rot[i] for i in group]
            wg = None if weights is None else [weights[i] for i in group]
            a_min, a_max = min(values), max(values)
            phi_t = self._group_root(values, frg, wg)
            base_lo, base_hi = -f_max - a_min, f_max - a_max
            lo, hi = base_lo, base_hi
            for pos, sign, _ in locks:
                if sign > 0.0:
                    lo = max(lo, f_min - values[pos])
                else:
                    hi = min(hi, -f_min - values[pos])
            # With a rotor lost, a reversal in the free group is costlier than in a healthy vehicle: the
            # reversing rotor is uncontrolled for up to 0.36 s (§III-B) and the pinned group has no bias to
            # stand in for it, so two uncontrolled rotors of the free group leave the wrench map of the
            # controlled rotors rank deficient (measured: figure8, rotor 8 stopped, the power-optimal bias
            # drifted rotors 3 and 4 into reversal 0.3 s after the drop and the loop lost the figure).  So
            # the bias keeps every rotor's direction whenever one does (eq. 74-75 with all the group's
            # signs locked); the cost eq. 71 is convex in phi (|y|^1.5 and the quadratic both are), so the
            # best such bias is its minimiser phi~* clamped to that interval.
            keep_lo, keep_hi = lo, hi
            for i, x in zip(group, values):
                if last_sign[i] > 0.0:
                    keep_lo = max(keep_lo, f_min - x)
                elif last_sign[i] < 0.0:
                    keep_hi = min(keep_hi, -f_min - x)
            found = True
            if keep_lo <= keep_hi:
                phi, used, kept = min(max(phi_t, keep_lo), keep_hi), self._tau, [pos for pos, _, _ in locks]
            elif lo <= phi_t <= hi and all(not (-f_min < x + phi_t < f_min) for x in values):
                phi, used, kept = phi_t, self._tau, [pos for pos, _, _ in locks]
            else:
                found, phi, used, kept = self._group_solve(values, frg, wg, locks, phi_t, lo, hi, base_lo, base_hi,
                                                           t, [last_sign[i] for i in group])
            tau_used = min(tau_used, used)
            for pos in kept:
                locked_out[group[pos]] = True
            if not found:
                phi = phi_t
                saturated = True
                for i, x in zip(group, values):
                    thrust[i] = _kernels._clip_magnitude(x + phi, f_min, f_max, last_sign[i])
            else:
                for i, x in zip(group, values):
                    thrust[i] = x + phi
            bias.append(phi)
        self._remember_directions([x if not failed[i] else 0.0 for i, x in enumerate(thrust)], t)
        inv_cf = self._inv_cf
        thrust_array = np.array(thrust)
        return AllocationResult(
            thrust_array,
            np.array([m * math.copysign(math.sqrt(abs(f) * inv_cf), f) for f, m in zip(thrust, speed_mask)]),
            self._b_eff @ thrust_array,
            np.array(bias),
            saturated,
            scale,
            np.array(locked_out, dtype=bool),
            tau_used,
        )

    def _group_root(self, values: list[float], f_rot: list[float], weights: list[float] | None) -> float:
        """Eq. 77 for one group of B^+ v ``values`` without a warm start: phi~* (eq. 70 weighted by
        ``weights`` unless they are None or all 1), through the kernel's root."""
        if weights is None or all(x == 1.0 for x in weights):
            phi_q = (sum(f_rot) - sum(values)) / len(values)    # minimiser of the quadratic part alone
            w_sum = float(len(values))
        else:
            w_sum = sum(weights)
            phi_q = sum(x * (f - y) for x, f, y in zip(weights, f_rot, values)) / w_sum
        return _kernels._root(np.array(values), np.array(f_rot), self._c_pow, self._c_quad, min(values), max(values),
                              0.0, phi_q, w_sum)

    def _group_solve(self, values: list[float], f_rot: list[float], weights: list[float] | None,
                     locks: list[tuple[int, float, float]], phi_t: float, lo: float, hi: float, base_lo: float,
                     base_hi: float, t: float, last: list[float]) -> tuple[bool, float, float, list[int]]:
        """Eq. 76-78 for one group whose phi~* is not in Phi_hyst, through the kernel's _solve_group (no
        open-loop hold): (found, phi*, tau_hyst used, positions of the locks kept)."""
        m = len(values)
        active = np.zeros(m, dtype=bool)
        lock_sign = np.zeros(m)
        lock_rev = np.zeros(m)
        for pos, sign, reversal in locks:
            active[pos], lock_sign[pos], lock_rev[pos] = True, sign, reversal
        weighted = weights is not None and any(x != 1.0 for x in weights)
        found, phi, used = _kernels._solve_group(
            np.array(values), np.array(f_rot), active, np.zeros(m, dtype=bool), 0, lock_sign, lock_rev, phi_t, lo,
            hi, base_lo, base_hi, t, self._f_min, self._tau, self._eps, self._power, self._drag_margin,
            np.array(last), weighted, np.array(weights) if weighted else np.ones(m))
        return found, phi, used, np.flatnonzero(active).tolist()

    # -- helpers for tests and tools ------------------------------------------
    def cost(self, rotor_thrust_cmd: Any, rotor_thrust: Any) -> float:
        """Objective of eq. 71 for thrust commands given the current thrusts."""
        f = np.asarray(rotor_thrust_cmd, dtype=float)
        fr = np.asarray(rotor_thrust, dtype=float)
        return float(np.sum((1.0 - self._eps) * np.abs(f) ** 1.5 + self._eps * (f - fr) ** 2))

    def is_attainable(self, wrench_cmd: Any) -> bool:
        """Whether feasible rotor thrusts (eq. 13) produce ``wrench_cmd`` (efficacy included); block structure only."""
        w = self._array(wrench_cmd, 6, "wrench_cmd")
        self._check_finite(w.tolist(), "wrench_cmd", 6)
        a = (self._pinv_eff @ w).tolist()
        if self._groups is None:
            if self._null_dim == 0:
                return all(self._f_min <= abs(x) <= self._f_max for x in a)
            raise ValueError("is_attainable needs a geometry with rotor groups or an empty null space")
        return all(_kernels._phi_nonempty(np.array([a[i] for i in g]), self._f_min, self._f_max) for g in self._groups)
