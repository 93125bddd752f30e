"""Reflex logic of the reflexive grasping controller (SaLoutos et al., ICRA 2023).

The controller in the paper closes the grasp loop inside the hand, from
proximity, contact and joint data, with no vision in the loop. This module holds
the stateless pieces of that logic as pure ``jax.numpy`` functions; the state
machine and the finger/arm controllers that call them live elsewhere.

Reflexes, briefly
-----------------
* Potential fields (collision avoidance and contour following). Each fingertip
  has three time-of-flight sensors, looking outward, forward and inward. A
  reading below its activation threshold switches on a virtual spring of
  stiffness ``K_i`` and rest length ``d_des_i`` along that direction. Outward
  and forward springs rest exactly at the threshold, so they can only push the
  fingertip away (obstacle avoidance). The inward spring rests closer than its
  threshold, so it pulls the fingertip toward a surface seen between
  ``d_des_in`` and ``d_thresh_in`` and pushes it off a surface closer than
  ``d_des_in``; the fingertip therefore tracks the object's contour and wraps
  around it while the arm advances.
* Grasp triggers. During the approach, a grasp may start early when the palm
  sensor sees the object close (``near``), or farther away (``far``) with both
  fingertips already wrapped (``tips``), or when a forward sensor is blocked
  (``occlude``), or, failing all of these, when the hand reaches its target.
* Re-grasp planning. After an attempt, the object is modelled as a vertical
  cylinder (a circle in the gripper's horizontal plane) fitted to the two
  contacts; where its centre sits relative to the fingertips, and its radius,
  select one of three re-grasps.
* Success test. Both fingertips nearly still, both contact normal forces
  above a floor, and the palm sensor still seeing the object.

Conventions
-----------
* SI units throughout (m, N, N/m, rad, m/s, s). Table II of the paper is given
  in cm and degrees; it is converted once, visibly, in the ``ReflexParams``
  defaults.
* Results are float32, bool or int32. Every argument may be a Python float or
  an array; leading dimensions broadcast against each other (and against the
  parameter leaves, which may themselves be batched), and the result has the
  broadcast batch shape. Trailing vector axes are spelled out per function.
* No Python control flow depends on array values, so every function works under
  ``jax.jit`` and ``jax.vmap``. ``ReflexParams`` is a pytree whose fields are
  all data leaves, so parameter sweeps can be vmapped too.
* Gripper frame: x from the palm toward the fingertips ("forward"), y toward
  the left finger, z up. The left finger sits at +y, the right at -y.
* Proximity vector ``d`` (paper eq. 2), shape ``(..., 7)``:
  ``[d_l_out, d_l_forward, d_l_in, d_palm, d_r_in, d_r_forward, d_r_out]``;
  the ``D_*`` constants name the indices.
* Potential-field output: the signed coefficients along the fingertip's own
  unit vectors ``(e_out, e_forward, e_in)``, each pointing from the fingertip
  toward what the corresponding sensor looks at. Positive means attraction
  toward the sensed surface, negative means repulsion. Turning them into a
  Cartesian force needs the fingertip pose, which the caller owns.
* Contact normals ``n_l``, ``n_r`` point from the contact point into the
  object, i.e. toward the centre of the fitted circle.

Choices the paper leaves open, and why
--------------------------------------
* ``theta_close`` and the fingertip angle ``q_tip``. The paper uses both in
  beta_tips but gives neither a value nor a definition. Here ``q_tip`` is the
  angle, in the horizontal plane, of the fingertip's forward (distal-link)
  axis, measured from the finger's inward lateral direction (toward the other
  finger) toward +x: pi/2 for a finger pointing straight forward (the open
  pose), 0 for one pointing straight at the other finger, negative once it
  curls back toward the palm (see ``tip_angle``). The angle is measured per
  finger so one threshold serves both sides. ``theta_close = 30 deg`` means
  the fingertip has turned at least 60 deg from the open pose and now points
  more inward than forward: it has reached around the far side of whatever is
  between the fingers, which is what "wrapped around the object" requires;
  the 15 deg margin past the 45 deg halfway mark keeps a partly turned finger
  (e.g. one merely following a wide object's side) from counting.
  Branch cut: a finger pointing straight outward (away from the other finger)
  reads +/-pi; such a pose does not occur in a grasp.
* How the beta conditions combine (``trigger_grasp``): a reading of the
  paper chosen by ``ControllerParams.trigger`` among ``TRIGGER_RULES``; the
  default is ``near | (far & tips) | occlude | at_target``; the reasons are
  in that function's docstring.
* Strict inequalities everywhere, as written in the paper: a reading exactly
  at a threshold does not activate anything.
* Circle fit (``estimate_object``). Contact normals are projected onto the
  horizontal plane and renormalised, since the model is a vertical cylinder
  and only the horizontal direction to its axis matters. The least-squares
  problem is regularised toward "centre at the contacts' midpoint, radius 0"
  rather than toward the gripper origin, so the estimate does not depend on
  where the frame origin lies and degrades to the midpoint with zero radius
  when the two normals are parallel and carry no radius information. A
  negative fitted radius (normals diverging) is clipped to 0.
* Where gamma_a enters (``is_antipodal``). The paper lists the antipodal angle
  threshold but not where it is used. Here it decides whether a stalled grasp
  is a stable pinch: contact normals that oppose each other within gamma_a
  give a force-closure pinch, which is given time to settle; a grasp that is
  not antipodal goes to re-grasp planning. The controllers module uses it
  that way.
* ``t_fail`` is carried in ``ReflexParams`` for the controller's timer; no
  function here uses it.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "CM",
    "DEG",
    "D_L_OUT",
    "D_L_FORWARD",
    "D_L_IN",
    "D_PALM",
    "D_R_IN",
    "D_R_FORWARD",
    "D_R_OUT",
    "REGRASP_PINCH_PULL",
    "REGRASP_PINCH_BACK",
    "REGRASP_POWER_WRAP",
    "ReflexParams",
    "potential_field_force",
    "grasp_triggers",
    "tip_angle",
    "trigger_grasp",
    "TRIGGER_RULES",
    "occlusion_regrasp",
    "estimate_object",
    "is_antipodal",
    "plan_regrasp",
    "grasp_success",
]

# Unit conversions to SI.
CM = 0.01  # m per cm
DEG = math.pi / 180.0  # rad per degree

# Indices into the proximity vector d (paper eq. 2).
D_L_OUT = 0
D_L_FORWARD = 1
D_L_IN = 2
D_PALM = 3
D_R_IN = 4
D_R_FORWARD = 5
D_R_OUT = 6

# Re-grasp plans returned by plan_regrasp.
REGRASP_PINCH_PULL = 0  # object beyond both tips: pinch, pull it in, re-pinch
REGRASP_PINCH_BACK = 1  # small object behind both tips: slide tips back, pinch
REGRASP_POWER_WRAP = 2  # anything else: extend fingers and wrap (power grasp)

# Tikhonov weight of the circle fit (dimensionless, like the normal matrix
# entries, which are O(1)). Small enough to bias the radius by ~1e-6
# relative in well-posed cases, large enough to keep the solve finite.
_FIT_REG = 1e-6
# Horizontal normal components shorter than this are treated as "no direction".
_NORMAL_EPS = 1e-6

_F32 = jnp.float32


def _f32(x):
  return jnp.asarray(x, dtype=_F32)


@dataclasses.dataclass(frozen=True)
class ReflexParams:
  """Parameters of the reflexes, SI units; defaults are the paper's Table II.

  Every field is a pytree data leaf: a scalar normally, or an array of any
  batch shape for parameter sweeps (broadcast against the inputs, or vmapped).
  Change fields with ``dataclasses.replace``.

  Fields:
      d_thresh_out, d_thresh_forward, d_thresh_in: activation distances of the
          outward / forward / inward potential fields [m].
      d_des_in: rest length of the inward field [m]; must be < d_thresh_in.
          (Outward and forward rest lengths equal their thresholds.)
      k_out, k_forward, k_in: potential-field stiffnesses [N/m].
      d_near, d_far: palm-distance grasp triggers [m].
      d_occlude: forward-sensor occlusion trigger [m].
      gamma_a: antipodal angle threshold [rad].
      r_power: radius below which a wrapped object is re-grasped by pinching
          back rather than by a power wrap [m].
      gamma_v: fingertip speed below which a tip counts as still [m/s].
      gamma_f: contact normal force a successful grasp must exceed [N].
      t_fail: time allowed for a grasp attempt before it fails [s].
      theta_close: fingertip angle below which a tip counts as wrapped [rad];
          not in the paper, see the module docstring for the convention.
  """

  d_thresh_out: float = 9 * CM
  d_thresh_forward: float = 9 * CM
  d_thresh_in: float = 9 * CM
  d_des_in: float = 6 * CM
  k_out: float = 20.0
  k_forward: float = 30.0
  k_in: float = 12.0
  d_near: float = 5 * CM
  d_far: float = 9 * CM
  d_occlude: float = 4 * CM
  gamma_a: float = 20 * DEG
  r_power: float = 3 * CM
  gamma_v: float = 0.2
  gamma_f: float = 0.5
  t_fail: float = 3.0
  theta_close: float = 30 * DEG

  _NONNEGATIVE = (
      "d_thresh_out",
      "d_thresh_forward",
      "d_thresh_in",
      "d_des_in",
      "k_out",
      "k_forward",
      "k_in",
      "d_near",
      "d_far",
      "d_occlude",
      "gamma_a",
      "r_power",
      "gamma_v",
      "gamma_f",
      "t_fail",
  )

  def validate(self) -> None:
    """Raise ValueError if any field holds an impossible value.

    Host-side check on concrete values (Python floats or arrays; batched
    fields are checked elementwise); do not call it on traced parameters.
    Rejected: NaN anywhere; negative distances, stiffnesses, speeds,
    forces, times or gamma_a; gamma_a above pi; theta_close outside
    [-pi, pi]; d_des_in >= d_thresh_in; d_near > d_far.
    """
    vals = {}
    for f in dataclasses.fields(self):
      given = getattr(self, f.name)
      v = np.asarray(given)
      if v.dtype.kind not in "biuf":  # numpy would read "0.05" as a number, or fail obscurely
        raise ValueError(f"ReflexParams.{f.name} must be a number or an array of numbers, got "
                         f"{given!r}")
      vals[f.name] = v.astype(np.float64)
    for name, v in vals.items():
      if np.any(np.isnan(v)):
        raise ValueError(f"ReflexParams.{name} is NaN")
    for name in self._NONNEGATIVE:
      if np.any(vals[name] < 0):
        raise ValueError(
            f"ReflexParams.{name} must be >= 0, got {vals[name]}"
        )
    if np.any(vals["gamma_a"] > math.pi):
      raise ValueError(
          f"ReflexParams.gamma_a must be <= pi rad, got {vals['gamma_a']}"
      )
    if np.any(np.abs(vals["theta_close"]) > math.pi):
      raise ValueError(
          "ReflexParams.theta_close must lie in [-pi, pi] rad, got "
          f"{vals['theta_close']}"
      )
    if np.any(vals["d_des_in"] >= vals["d_thresh_in"]):
      raise ValueError(
          "ReflexParams.d_des_in must be < d_thresh_in (the inward field "
          f"rests inside its activation range), got d_des_in="
          f"{vals['d_des_in']}, d_thresh_in={vals['d_thresh_in']}"
      )
    if np.any(vals["d_near"] > vals["d_far"]):
      raise ValueError(
          f"ReflexParams.d_near must be <= d_far, got d_near="
          f"{vals['d_near']}, d_far={vals['d_far']}"
      )


# Register after class creation so the ClassVar-like _NONNEGATIVE tuple (not a
# dataclass field, it has no annotation) stays out of the pytree.
jax.tree_util.register_dataclass(
    ReflexParams,
    data_fields=[f.name for f in dataclasses.fields(ReflexParams)],
    meta_fields=[],
)


def _spring(d, d_thresh, d_des, k):
  """Signed coefficient of one potential field, zero when inactive."""
  active = d < d_thresh  # strict: a reading at the threshold is inactive
  return jnp.where(active, k * (d - d_des), jnp.zeros_like(d))


def potential_field_force(d_out, d_forward, d_in, params: ReflexParams):
  """Potential-field force on one fingertip (paper eqs. 3-5).

  Args:
      d_out, d_forward, d_in: proximity readings of one fingertip [m], any
          broadcast-compatible shapes ``(...)``.
      params: ReflexParams.

  Returns:
      float32 ``(..., 3)``: force coefficients [N] along the fingertip's
      ``(e_out, e_forward, e_in)`` unit vectors, each vector pointing toward
      what its sensor sees. Positive = attraction, negative = repulsion.
      Out/forward rest at their thresholds, so their coefficients are <= 0;
      the inward one is > 0 for d_des_in < d_in < d_thresh_in and < 0 for
      d_in < d_des_in.
  """
  d_out, d_forward, d_in = _f32(d_out), _f32(d_forward), _f32(d_in)
  p = jax.tree_util.tree_map(_f32, params)
  f_out = _spring(d_out, p.d_thresh_out, p.d_thresh_out, p.k_out)
  f_fwd = _spring(d_forward, p.d_thresh_forward, p.d_thresh_forward, p.k_forward)
  f_in = _spring(d_in, p.d_thresh_in, p.d_des_in, p.k_in)
  f_out, f_fwd, f_in = jnp.broadcast_arrays(f_out, f_fwd, f_in)
  return jnp.stack([f_out, f_fwd, f_in], axis=-1)


def grasp_triggers(d, q_tip_l, q_tip_r, params: ReflexParams):
  """Early grasp-trigger conditions beta_near, beta_far, beta_tips, beta_occlude.

  Args:
      d: proximity vector ``(..., 7)`` [m] in eq. 2 order (see ``D_*``).
      q_tip_l, q_tip_r: fingertip angles ``(...)`` [rad], convention of
          ``tip_angle``.
      params: ReflexParams.

  Returns:
      ``(near, far, tips, occlude)``, bool arrays of the broadcast batch shape:
      near = d_palm < d_near; far = d_palm < d_far;
      tips = both q_tip < theta_close (both fingertips wrapped inward);
      occlude = either forward reading < d_occlude.
  """
  d = _f32(d)
  q_l, q_r = _f32(q_tip_l), _f32(q_tip_r)
  p = jax.tree_util.tree_map(_f32, params)
  d_palm = d[..., D_PALM]
  near = d_palm < p.d_near
  far = d_palm < p.d_far
  tips = (q_l < p.theta_close) & (q_r < p.theta_close)
  occlude = (d[..., D_L_FORWARD] < p.d_occlude) | (d[..., D_R_FORWARD] < p.d_occlude)
  return tuple(jnp.broadcast_arrays(near, far, tips, occlude))


def tip_angle(e_forward_xy, side):
  """Fingertip angle q_tip from the fingertip's forward axis.

  Args:
      e_forward_xy: ``(..., 2)`` x, y components, in the gripper frame, of
          the fingertip's forward (distal-link) unit vector. Only the
          direction matters; the length need not be 1.
      side: +1 for the left finger (at +y, inward = -y), -1 for the right
          finger (at -y, inward = +y); scalar or ``(...)``.

  Returns:
      float32 ``(...)`` angle [rad] = atan2(x, -side * y): measured from the
      finger's inward direction toward +x. pi/2 pointing forward, 0 pointing
      at the other finger, -pi/2 pointing back at the palm, +/-pi pointing
      outward.
  """
  e = _f32(e_forward_xy)
  side = _f32(side)
  return jnp.arctan2(e[..., 0], -side * e[..., 1])


# How the beta conditions combine into a grasp start (``trigger_grasp``). The paper lists the
# conditions and says that "several conditions can trigger an early grasp attempt", that an
# occluded finger "cannot proceed with the grasp" and that the controller "can rely on the
# re-grasping if a finger is blocked"; it does not say whether occlusion alone starts a grasp.
TRIGGER_RULES = ("any", "palm_sees_occlusion", "occlusion_regrasps")


def _check_rule(rule: str) -> None:
  """Refuse a trigger reading that is not one of ``TRIGGER_RULES``."""
  if rule not in TRIGGER_RULES:
    raise ValueError(f"unknown trigger rule {rule!r}; use one of {TRIGGER_RULES}")


def trigger_grasp(near, far, tips, occlude, at_target, rule: str = "any"):
  """Whether to start a grasp now, by the reading ``rule`` of the paper (``TRIGGER_RULES``):

  * ``"any"``: ``near | (far & tips) | occlude | at_target``; every condition is a trigger of
    its own (an occluded finger closes the hand, and a poor grasp is left to re-grasping).
  * ``"palm_sees_occlusion"``: ``near | (far & (tips | occlude)) | at_target``; occlusion
    starts a grasp only where the palm sees the object between the fingers.
  * ``"occlusion_regrasps"``: the grasp starts as in ``"palm_sees_occlusion"``; an occlusion
    with the palm not seeing the object close starts a re-grasp instead (``occlusion_regrasp``).

  Reasons common to all: near alone suffices (the palm sees the object close, so it is deep
  between the fingers); far alone is too weak (the palm could be seeing an object beside a
  finger), but far with both fingertips wrapped inward means the object is enclosed; reaching
  the target with no trigger starts a grasp anyway, as the paper specifies.

  Args: bool arrays (or Python bools) of broadcast-compatible shapes; ``rule`` a static string.
  Returns: bool array of the broadcast shape.
  """
  _check_rule(rule)
  near, far, tips, occlude, at_target = (
      jnp.asarray(x, dtype=bool) for x in (near, far, tips, occlude, at_target)
  )
  if rule == "any":
    return near | (far & tips) | occlude | at_target
  return near | (far & (tips | occlude)) | at_target


def occlusion_regrasp(near, far, occlude, at_target, palm_sees, rule: str = "any"):
  """Whether an occluded finger starts a re-grasp of what the palm sees, rather than a grasp:
  under ``"occlusion_regrasps"`` only, when a forward sensor is blocked while the palm sees
  something (``palm_sees``: a reading short of the sensor's cut-off) but not close enough for
  a grasp (neither near nor far) and the target is not reached. Under the other rules never.
  """
  _check_rule(rule)
  if rule != "occlusion_regrasps":
    return jnp.zeros(jnp.broadcast_shapes(*(jnp.shape(x) for x in (near, far, occlude))),
                     bool)
  near, far, occlude, at_target, palm_sees = (
      jnp.asarray(x, dtype=bool) for x in (near, far, occlude, at_target, palm_sees)
  )
  return occlude & palm_sees & ~near & ~far & ~at_target


def _unit_xy(n):
  """Horizontal part of n renormalised; zero where it is (nearly) vertical."""
  nxy = n[..., :2]
  norm = jnp.sqrt(jnp.sum(nxy * nxy, axis=-1, keepdims=True))
  ok = norm > _NORMAL_EPS
  safe = jnp.where(ok, norm, jnp.ones_like(norm))  # no 0/0, no NaN gradient
  return jnp.where(ok, nxy / safe, jnp.zeros_like(nxy))


def estimate_object(p_l, n_l, p_r, n_r):
  """Fit a circle (vertical cylinder) to two contacts in the gripper frame.

  Unknowns (cx, cy, r) satisfy, in the horizontal plane,
  ``c - r * n_l = p_l`` and ``c - r * n_r = p_r`` (4 equations). They are
  solved in the least-squares sense with a small Tikhonov term pulling
  toward ``c = midpoint(p_l, p_r), r = 0``. The regularised 3x3 normal
  equations are solved in closed form: with m the midpoint,
  delta = p_l - p_r, s = n_l + n_r, dn = n_l - n_r and weight lam,

      r = -(dn . delta) / (|dn|^2 + 2 lam + lam |s|^2 / (2 + lam))
      c = m + r s / (2 + lam)

  The denominator is a sum of non-negative terms, so it is >= 2 lam > 0 and
  never cancels to zero in float32, even for parallel normals (then r = 0,
  c = m). Two exactly antipodal contacts give the midpoint and, up to a
  relative lam/2, half their distance.

  Args:
      p_l, p_r: contact points ``(..., 3)`` [m], gripper frame.
      n_l, n_r: contact normals ``(..., 3)``, pointing into the object.
          Their horizontal parts are renormalised (a near-vertical normal
          carries no horizontal direction and is treated as zero).

  Returns:
      ``(center, radius)``: float32 ``(..., 3)`` [m] with z the mean contact
      height, and float32 ``(...)`` [m] clipped to >= 0.
  """
  p_l, n_l, p_r, n_r = jnp.broadcast_arrays(_f32(p_l), _f32(n_l), _f32(p_r), _f32(n_r))
  u_l, u_r = _unit_xy(n_l), _unit_xy(n_r)
  mid = 0.5 * (p_l + p_r)
  delta = p_l[..., :2] - p_r[..., :2]
  s = u_l + u_r
  dn = u_l - u_r
  lam = _F32(_FIT_REG)
  s2 = jnp.sum(s * s, axis=-1)
  denom = jnp.sum(dn * dn, axis=-1) + 2 * lam + lam * s2 / (2 + lam)
  r = -jnp.sum(dn * delta, axis=-1) / denom
  c_xy = mid[..., :2] + r[..., None] * s / (2 + lam)
  center = jnp.concatenate([c_xy, mid[..., 2:3]], axis=-1)
  return center, jnp.maximum(r, _F32(0.0))


def is_antipodal(n_l, n_r, params: ReflexParams):
  """Whether two contact normals are antipodal within gamma_a.

  The angle between n_l and -n_r, both projected on the horizontal plane,
  must be strictly below gamma_a. This is where gamma_a enters: antipodal
  contacts form a stable pinch that is given time to settle, while a stalled
  grasp that is not antipodal is sent to re-grasp planning.

  Args:
      n_l, n_r: contact normals ``(..., 3)`` (any length), pointing into the
          object.
      params: ReflexParams.

  Returns:
      bool ``(...)``. False when either normal has no horizontal component
      (no direction to compare).
  """
  n_l, n_r = _f32(n_l), _f32(n_r)
  a = n_l[..., :2]
  b = -n_r[..., :2]
  # atan2(|a x b|, a . b) is accurate near 0 where acos(dot) is not.
  cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
  dot = jnp.sum(a * b, axis=-1)
  angle = jnp.arctan2(jnp.abs(cross), dot)
  has_dir = (jnp.sum(a * a, axis=-1) > _NORMAL_EPS**2) & (
      jnp.sum(b * b, axis=-1) > _NORMAL_EPS**2
  )
  return has_dir & (angle < _f32(params.gamma_a))


def plan_regrasp(x_obj, r_obj, x_tip_l, x_tip_r, params: ReflexParams):
  """Choose a re-grasp from the object's position relative to the fingertips.

  Args:
      x_obj: estimated object-centre x in the gripper frame [m], ``(...)``.
      r_obj: estimated object radius [m], ``(...)``.
      x_tip_l, x_tip_r: fingertip x in the gripper frame [m], ``(...)``.
      params: ReflexParams.

  Returns:
      int32 ``(...)``:
      REGRASP_PINCH_PULL if the object is beyond both tips (strictly);
      REGRASP_PINCH_BACK if it is behind both tips and r_obj < r_power;
      REGRASP_POWER_WRAP otherwise (mixed sides, ties, a large object behind
      both tips, and NaN inputs, since every comparison with NaN is False).
  """
  x_obj, r_obj = _f32(x_obj), _f32(r_obj)
  x_l, x_r = _f32(x_tip_l), _f32(x_tip_r)
  beyond = (x_obj > x_l) & (x_obj > x_r)
  behind_small = (x_obj < x_l) & (x_obj < x_r) & (r_obj < _f32(params.r_power))
  code = jnp.where(
      beyond,
      jnp.int32(REGRASP_PINCH_PULL),
      jnp.where(
          behind_small, jnp.int32(REGRASP_PINCH_BACK), jnp.int32(REGRASP_POWER_WRAP)
      ),
  )
  return code.astype(jnp.int32)


def grasp_success(v_tip_l, v_tip_r, f_z_l, f_z_r, d_palm, params: ReflexParams):
  """Grasp success test beta_success (paper eq. 9).

  Args:
      v_tip_l, v_tip_r: fingertip speeds [m/s], ``(...)``.
      f_z_l, f_z_r: contact normal forces [N], ``(...)``; sign ignored.
      d_palm: palm proximity reading [m], ``(...)``.
      params: ReflexParams.

  Returns:
      bool ``(...)``: both tips slower than gamma_v, both |f_z| above
      gamma_f, and d_palm < d_far (the palm still sees the object).
  """
  v_l, v_r = _f32(v_tip_l), _f32(v_tip_r)
  f_l, f_r = _f32(f_z_l), _f32(f_z_r)
  d_palm = _f32(d_palm)
  p = jax.tree_util.tree_map(_f32, params)
  return (
      (v_l < p.gamma_v)
      & (v_r < p.gamma_v)
      & (jnp.abs(f_l) > p.gamma_f)
      & (jnp.abs(f_r) > p.gamma_f)
      & (d_palm < p.d_far)
  )
