"""Tests for mjx_reflex.control.reflexes."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from mjx_reflex.control import reflexes as rx
from mjx_reflex.control.reflexes import ReflexParams

P = ReflexParams()
FAST = settings(max_examples=60, deadline=None)

any_float = st.floats(allow_nan=True, allow_infinity=True, width=32)
finite_dist = st.floats(min_value=-1.0, max_value=1.0, width=32)


def _d(**entries):
  """A proximity vector, all far (1 m) except the named entries."""
  d = np.full(7, 1.0, np.float32)
  for name, value in entries.items():
    d[getattr(rx, name)] = value
  return d


# --------------------------------------------------------------- parameters


def test_defaults_match_table_ii_in_si():
  expected = dict(
      d_thresh_out=0.09, d_thresh_forward=0.09, d_thresh_in=0.09, d_des_in=0.06,
      k_out=20.0, k_forward=30.0, k_in=12.0,
      d_near=0.05, d_far=0.09, d_occlude=0.04,
      gamma_a=math.radians(20.0), r_power=0.03,
      gamma_v=0.2, gamma_f=0.5, t_fail=3.0,
      theta_close=math.pi / 6,
  )
  names = [f.name for f in dataclasses.fields(ReflexParams)]
  assert names == list(expected)  # field order is part of the API
  for name, value in expected.items():
    assert getattr(P, name) == pytest.approx(value, rel=1e-12), name
  P.validate()


def test_params_is_pytree_with_all_fields_as_leaves():
  leaves, treedef = jax.tree_util.tree_flatten(P)
  assert len(leaves) == len(dataclasses.fields(ReflexParams))
  rebuilt = jax.tree_util.tree_unflatten(treedef, [2 * x for x in leaves])
  assert rebuilt.k_in == 24.0
  q = dataclasses.replace(P, k_in=5.0)
  assert q.k_in == 5.0 and P.k_in == 12.0
  with pytest.raises(dataclasses.FrozenInstanceError):
    P.k_in = 1.0


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(d_thresh_out=-0.01), "d_thresh_out"),
        (dict(k_forward=-1.0), "k_forward"),
        (dict(t_fail=-0.5), "t_fail"),
        (dict(d_occlude=-1e-3), "d_occlude"),
        (dict(d_des_in=0.09), "d_des_in"),
        (dict(d_des_in=0.10), "d_des_in"),
        (dict(d_near=0.10), "d_near"),
        (dict(gamma_v=float("nan")), "gamma_v"),
        (dict(gamma_a=4.0), "gamma_a"),
    ],
)
def test_validate_rejects_impossible_values(changes, match):
  with pytest.raises(ValueError, match=match):
    dataclasses.replace(P, **changes).validate()


def test_validate_accepts_edge_values_and_batched_fields():
  dataclasses.replace(P, d_near=P.d_far, d_des_in=0.0).validate()
  dataclasses.replace(P, k_in=np.array([1.0, 2.0])).validate()
  with pytest.raises(ValueError, match="k_in"):
    dataclasses.replace(P, k_in=np.array([1.0, -2.0])).validate()



def test_validate_bounds_the_angles_at_pi_inclusive():
  dataclasses.replace(P, gamma_a=math.pi, theta_close=-math.pi).validate()
  dataclasses.replace(P, theta_close=math.pi).validate()
  for theta in (3.2, -3.2):
    with pytest.raises(ValueError, match=rf"^ReflexParams\.theta_close must lie in \[-pi, pi\] "
                                         rf"rad, got {theta}$"):
      dataclasses.replace(P, theta_close=theta).validate()


@pytest.mark.parametrize("value", ["0.05", None, [0.05, "x"]])
def test_validate_names_a_value_that_is_not_a_number(value):
  with pytest.raises(ValueError, match=r"^ReflexParams\.d_near must be a number or an array of "
                                       r"numbers, got "):
    dataclasses.replace(P, d_near=value).validate()


def test_validate_takes_integers_and_jax_arrays_as_numbers():
  dataclasses.replace(P, k_in=12, t_fail=np.int32(3)).validate()
  dataclasses.replace(P, k_in=jnp.array([1.0, 2.0], jnp.float32)).validate()
  with pytest.raises(ValueError, match=r"^ReflexParams\.d_des_in must be < d_thresh_in \(the "
                     r"inward field rests inside its activation range\), got d_des_in=1\.0, "
                     r"d_thresh_in=1\.0$"):
    dataclasses.replace(P, d_des_in=1, d_thresh_in=1).validate()  # compared as numbers


# ----------------------------------------------------------- potential field


def test_potential_field_threshold_edges_and_values():
  f = np.asarray(rx.potential_field_force(0.09, 0.09, 0.09, P))
  assert f.dtype == np.float32 and f.shape == (3,)
  np.testing.assert_array_equal(f, [0.0, 0.0, 0.0])  # at threshold: inactive

  f = np.asarray(rx.potential_field_force(0.05, 0.06, 0.075, P))
  np.testing.assert_allclose(
      f, [20 * (0.05 - 0.09), 30 * (0.06 - 0.09), 12 * (0.075 - 0.06)], atol=1e-6
  )
  assert f[2] == pytest.approx(0.18, abs=1e-6)  # attraction

  f = np.asarray(rx.potential_field_force(0.2, 0.2, 0.03, P))
  np.testing.assert_allclose(f, [0.0, 0.0, -0.36], atol=1e-6)  # repulsion

  # Just below threshold: active, with the (tiny) spring value.
  f = np.asarray(rx.potential_field_force(0.0899, 0.0899, 0.0899, P))
  np.testing.assert_allclose(
      f, [20 * -1e-4, 30 * -1e-4, 12 * (0.0899 - 0.06)], rtol=1e-3
  )
  assert f[0] < 0 and f[1] < 0

  # Inward: exactly at the rest length gives zero force.
  assert float(rx.potential_field_force(1.0, 1.0, 0.06, P)[2]) == pytest.approx(
      0.0, abs=1e-7
  )


def test_potential_field_uses_params():
  q = dataclasses.replace(P, d_thresh_in=0.12, d_des_in=0.1, k_in=50.0)
  f = np.asarray(rx.potential_field_force(1.0, 1.0, 0.11, q))
  np.testing.assert_allclose(f, [0.0, 0.0, 50 * 0.01], rtol=1e-5)


@FAST
@given(finite_dist, finite_dist, finite_dist)
def test_out_forward_never_attract_and_inward_sign(d_out, d_fwd, d_in):
  f = np.asarray(rx.potential_field_force(d_out, d_fwd, d_in, P))
  assert f[0] <= 0 and f[1] <= 0
  d_in32 = np.float32(d_in)
  if d_in32 > np.float32(P.d_des_in):
    assert f[2] >= 0
  elif d_in32 < np.float32(P.d_des_in):
    assert f[2] <= 0
  if d_in32 >= np.float32(P.d_thresh_in):
    assert f[2] == 0


@FAST
@given(any_float, any_float, any_float)
def test_potential_field_out_forward_nonpositive_for_any_float(d_out, d_fwd, d_in):
  f = np.asarray(rx.potential_field_force(d_out, d_fwd, d_in, P))
  assert not (f[0] > 0) and not (f[1] > 0)
  assert not np.isnan(f).any()  # NaN readings fail the comparison: inactive


# ------------------------------------------------------------------ triggers


def test_index_constants():
  assert (rx.D_L_OUT, rx.D_L_FORWARD, rx.D_L_IN, rx.D_PALM, rx.D_R_IN,
          rx.D_R_FORWARD, rx.D_R_OUT) == tuple(range(7))


def test_triggers_all_far_and_open():
  out = rx.grasp_triggers(_d(), math.pi / 2, math.pi / 2, P)
  assert [bool(x) for x in out] == [False, False, False, False]
  assert all(np.asarray(x).dtype == np.bool_ for x in out)


@pytest.mark.parametrize(
    "entry, value, expected",
    [
        # palm drives near/far; only the palm index does.
        ("D_PALM", 0.049, (True, True, False)),
        ("D_PALM", 0.05, (False, True, False)),  # at d_near: not near
        ("D_PALM", 0.089, (False, True, False)),
        ("D_PALM", 0.09, (False, False, False)),  # at d_far: not far
        # forward sensors drive occlusion.
        ("D_L_FORWARD", 0.039, (False, False, True)),
        ("D_R_FORWARD", 0.039, (False, False, True)),
        ("D_L_FORWARD", 0.04, (False, False, False)),  # at d_occlude
        ("D_R_FORWARD", 0.04, (False, False, False)),
        # every other entry drives nothing, however small.
        ("D_L_OUT", 0.0, (False, False, False)),
        ("D_L_IN", 0.0, (False, False, False)),
        ("D_R_IN", 0.0, (False, False, False)),
        ("D_R_OUT", 0.0, (False, False, False)),
    ],
)
def test_triggers_one_entry_at_a_time(entry, value, expected):
  near, far, tips, occlude = rx.grasp_triggers(_d(**{entry: value}), 1.0, 1.0, P)
  assert (bool(near), bool(far), bool(occlude)) == expected
  assert not bool(tips)


def test_tips_trigger_needs_both_fingers_strictly_below_theta_close():
  th = P.theta_close
  d = _d()
  assert bool(rx.grasp_triggers(d, 0.0, -0.3, P)[2])
  assert not bool(rx.grasp_triggers(d, 0.0, math.pi / 2, P)[2])
  assert not bool(rx.grasp_triggers(d, math.pi / 2, 0.0, P)[2])
  assert not bool(rx.grasp_triggers(d, np.float32(th), 0.0, P)[2])
  assert not bool(rx.grasp_triggers(d, 0.0, np.float32(th), P)[2])
  assert bool(rx.grasp_triggers(d, th - 1e-3, th - 1e-3, P)[2])


@pytest.mark.parametrize(
    "side, xy, expected",
    [
        (+1, (1.0, 0.0), math.pi / 2),   # left, forward
        (+1, (0.0, -1.0), 0.0),          # left, inward (toward -y)
        (+1, (-1.0, 0.0), -math.pi / 2),  # left, back at the palm
        (+1, (0.0, 1.0), math.pi),       # left, outward
        (-1, (1.0, 0.0), math.pi / 2),   # right, forward
        (-1, (0.0, 1.0), 0.0),           # right, inward (toward +y)
        (-1, (-1.0, 0.0), -math.pi / 2),  # right, back at the palm
        (-1, (0.0, -1.0), math.pi),      # right, outward
    ],
)
def test_tip_angle_cardinal_directions(side, xy, expected):
  q = rx.tip_angle(jnp.array(xy), side)
  assert q.dtype == jnp.float32 and q.shape == ()
  assert float(q) == pytest.approx(expected, abs=1e-6)


def test_tip_angle_is_mirror_symmetric_and_batched():
  ang = np.linspace(-1.0, 1.0, 9)
  left = np.stack([np.cos(ang), -np.sin(ang)], -1)  # rotated from forward toward -y
  right = left * np.array([1.0, -1.0])  # mirror image
  q_l = rx.tip_angle(left, +1)
  q_r = rx.tip_angle(right, -1)
  np.testing.assert_allclose(q_l, q_r, atol=1e-6)
  np.testing.assert_allclose(q_l, math.pi / 2 - ang, atol=1e-6)
  both = rx.tip_angle(np.stack([left, right]), np.array([[1.0], [-1.0]]))
  assert both.shape == (2, 9)


def test_trigger_grasp_truth_table():
  combos = np.array(np.meshgrid(*[[False, True]] * 5, indexing="ij")).reshape(5, -1)
  near, far, tips, occ, tgt = combos
  got = np.asarray(rx.trigger_grasp(near, far, tips, occ, tgt))
  np.testing.assert_array_equal(got, near | (far & tips) | occ | tgt)
  assert not bool(rx.trigger_grasp(False, True, False, False, False))  # far alone
  assert not bool(rx.trigger_grasp(False, False, True, False, False))  # tips alone
  assert bool(rx.trigger_grasp(False, True, True, False, False))


# (near, far, tips, occlude, at_target) -> whether a grasp starts under "any" and under the
# readings in which occlusion needs the palm to see the object, each case with why
TRIGGER_CASES = [
    ((1, 0, 0, 0, 0), True, True),    # the palm sees the object close
    ((0, 1, 0, 0, 0), False, False),  # far alone: an object beside a finger
    ((0, 0, 1, 0, 0), False, False),  # tips wrapped, the palm sees nothing
    ((0, 1, 1, 0, 0), True, True),    # far with both tips wrapped: enclosed
    ((0, 0, 0, 1, 0), True, False),   # an occluded finger alone
    ((0, 1, 0, 1, 0), True, True),    # occluded with the palm seeing the object
    ((0, 0, 1, 1, 0), True, False),   # occluded and wrapped, the palm sees nothing
    ((0, 0, 0, 0, 1), True, True),    # the target reached with no trigger
    ((0, 0, 0, 0, 0), False, False),
]


@pytest.mark.parametrize("case, any_, palm", TRIGGER_CASES)
def test_each_trigger_reading_starts_a_grasp_on_its_cases(case, any_, palm):
  assert bool(rx.trigger_grasp(*map(bool, case), rule="any")) is any_
  for rule in ("palm_sees_occlusion", "occlusion_regrasps"):
    out = rx.trigger_grasp(*case, rule=rule)  # 0/1 integers come out as booleans too
    assert out.dtype == jnp.bool_ and bool(out) is palm, rule


def test_trigger_readings_batch_and_refuse_an_unknown_rule():
  cases = np.array([c for c, _, _ in TRIGGER_CASES], bool).T
  want = np.array([p for _, _, p in TRIGGER_CASES])
  np.testing.assert_array_equal(rx.trigger_grasp(*cases, rule="palm_sees_occlusion"), want)
  with pytest.raises(ValueError, match="unknown trigger rule 'psychic'; use one of"):
    rx.trigger_grasp(True, False, False, False, False, rule="psychic")


def test_an_occluded_finger_starts_a_regrasp_only_under_its_reading():
  """occlusion_regrasp: occluded, the palm seeing something, but not near, not far and the
  target not reached; under the other readings never (a bool of the batch's shape)."""
  f = rx.occlusion_regrasp
  # near, far, occlude, at_target, palm_sees as 0/1 integers: booleans come out
  yes = f(0, 0, 1, 0, 1, rule="occlusion_regrasps")
  assert yes.dtype == jnp.bool_ and bool(yes)
  for case in ((1, 0, 1, 0, 1), (0, 1, 1, 0, 1), (0, 0, 1, 1, 1), (0, 0, 1, 0, 0),
               (0, 0, 0, 0, 1)):
    out = f(*case, rule="occlusion_regrasps")
    assert out.dtype == jnp.bool_ and not bool(out), case
  occl = np.array([True, True, False])
  for rule in ("any", "palm_sees_occlusion"):
    never = f(np.zeros(3, bool), np.zeros(3, bool), occl, False, True, rule=rule)
    assert never.shape == (3,) and never.dtype == jnp.bool_ and not never.any()
  np.testing.assert_array_equal(
      f(np.zeros(3, bool), np.zeros(3, bool), occl, False, True, rule="occlusion_regrasps"), occl)
  assert not bool(f(0, 0, 1, 0, 1))  # the default reading, "any", never re-grasps here
  with pytest.raises(ValueError, match="unknown trigger rule 'psychic'"):
    f(0, 0, 1, 0, 1, rule="psychic")


# ------------------------------------------------------- object estimation


def _circle_contacts(c, r, a_l, a_r, z_l=0.0, z_r=0.0):
  u_l = np.array([np.cos(a_l), np.sin(a_l), 0.0])
  u_r = np.array([np.cos(a_r), np.sin(a_r), 0.0])
  p_l = np.array([c[0], c[1], z_l]) + r * u_l
  p_r = np.array([c[0], c[1], z_r]) + r * u_r
  return p_l, -u_l, p_r, -u_r  # normals point into the object


@FAST
@given(
    cx=st.floats(0.0, 0.2), cy=st.floats(-0.1, 0.1), r=st.floats(0.005, 0.08),
    a_l=st.floats(0.0, 2 * math.pi), gap=st.floats(math.pi / 6, math.pi),
    z_l=st.floats(-0.05, 0.05), z_r=st.floats(-0.05, 0.05),
)
def test_estimate_object_recovers_exact_circle(cx, cy, r, a_l, gap, z_l, z_r):
  p_l, n_l, p_r, n_r = _circle_contacts((cx, cy), r, a_l, a_l + gap, z_l, z_r)
  center, radius = rx.estimate_object(p_l, n_l, p_r, n_r)
  assert center.dtype == jnp.float32 and center.shape == (3,)
  assert radius.dtype == jnp.float32 and radius.shape == ()
  np.testing.assert_allclose(center, [cx, cy, 0.5 * (z_l + z_r)], atol=1e-5)
  assert float(radius) == pytest.approx(r, abs=1e-5)


def test_estimate_object_antipodal_gives_midpoint_and_half_distance():
  p_l = np.array([0.10, 0.03, 0.02])
  p_r = np.array([0.12, -0.05, 0.04])
  n = (p_r - p_l)[:2] / np.linalg.norm((p_r - p_l)[:2])
  n_l = np.array([n[0], n[1], 0.0])
  center, radius = rx.estimate_object(p_l, n_l, p_r, -n_l)
  np.testing.assert_allclose(center, 0.5 * (p_l + p_r), atol=1e-7)
  assert float(radius) == pytest.approx(
      0.5 * np.linalg.norm((p_l - p_r)[:2]), rel=1e-5
  )


def test_estimate_object_normal_with_z_component_uses_horizontal_direction():
  p_l, n_l, p_r, n_r = _circle_contacts((0.1, 0.0), 0.04, math.pi / 2, -math.pi / 2)
  tilt = np.array([0.0, 0.0, 0.8])
  n_l = (0.6 * n_l + tilt)
  n_r = (0.6 * n_r + tilt)
  center, radius = rx.estimate_object(p_l, n_l, p_r, n_r)
  np.testing.assert_allclose(center, [0.1, 0.0, 0.0], atol=1e-6)
  assert float(radius) == pytest.approx(0.04, abs=1e-6)


@pytest.mark.parametrize(
    "n_l, n_r",
    [
        ([1.0, 0.0, 0.0], [1.0, 0.0, 0.0]),  # parallel normals
        ([0.0, 0.0, 1.0], [0.0, 0.0, -1.0]),  # vertical: no horizontal info
        ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),  # zero normals
    ],
)
def test_estimate_object_degenerate_is_finite(n_l, n_r):
  p_l, p_r = np.array([0.1, 0.03, 0.0]), np.array([0.1, -0.03, 0.0])
  center, radius = rx.estimate_object(p_l, n_l, p_r, n_r)
  assert np.isfinite(center).all() and np.isfinite(radius)
  # With no radius information the fit falls back to the midpoint, r = 0.
  np.testing.assert_allclose(center, 0.5 * (p_l + p_r), atol=1e-6)
  assert float(radius) == pytest.approx(0.0, abs=1e-6)


def test_estimate_object_treats_a_horizontal_part_at_the_threshold_as_none():
  # A horizontal part exactly 1e-6 long (its float32 square is float32(1e-12)) carries no
  # direction; ten times that is a direction, renormalised to unit length.
  p_l, p_r = np.array([0.1, 0.03, 0.0]), np.array([0.1, -0.03, 0.0])
  n_r = np.array([0.0, 1.0, 0.0])
  at = rx.estimate_object(p_l, [0.0, -1e-6, 1.0], p_r, n_r)
  vertical = rx.estimate_object(p_l, [0.0, 0.0, 1.0], p_r, n_r)
  above = rx.estimate_object(p_l, [0.0, -1e-5, 1.0], p_r, n_r)
  horizontal = rx.estimate_object(p_l, [0.0, -1.0, 0.0], p_r, n_r)
  for got, want in ((at, vertical), (above, horizontal)):
    np.testing.assert_array_equal(got[0], want[0])
    assert float(got[1]) == float(want[1])
  assert float(horizontal[1]) == pytest.approx(0.03, rel=1e-5)
  assert abs(float(vertical[1]) - 0.03) > 0.01  # the two readings differ, so the test can fail


def test_estimate_object_diverging_normals_clip_radius_to_zero():
  # Normals pointing away from each other: fitted r < 0, clipped.
  p_l, n_l, p_r, n_r = _circle_contacts((0.1, 0.0), 0.03, math.pi / 2, -math.pi / 2)
  _, radius = rx.estimate_object(p_l, -n_l, p_r, -n_r)
  assert float(radius) == 0.0


@FAST
@given(st.lists(st.floats(-1.0, 1.0), min_size=12, max_size=12))
def test_estimate_object_matches_regularised_least_squares(v):
  v = np.array(v)
  p_l, p_r = 0.1 * v[0:3], 0.1 * v[3:6]
  n_l, n_r = v[6:9], v[9:12]
  nl_xy, nr_xy = n_l[:2], n_r[:2]
  # The reference below assumes well-defined horizontal normals.
  assume(min(np.linalg.norm(nl_xy), np.linalg.norm(nr_xy)) >= 0.1)
  u_l, u_r = nl_xy / np.linalg.norm(nl_xy), nr_xy / np.linalg.norm(nr_xy)
  # Nearly parallel normals are ill-conditioned in float32; finiteness
  # there is tested separately.
  assume(np.linalg.norm(u_l - u_r) >= 0.2)
  mid = 0.5 * (p_l + p_r)[:2]
  lam = 1e-6
  a = np.array([[1, 0, -u_l[0]], [0, 1, -u_l[1]], [1, 0, -u_r[0]], [0, 1, -u_r[1]]])
  b = np.concatenate([p_l[:2] - mid, p_r[:2] - mid])
  sol = np.linalg.solve(a.T @ a + lam * np.eye(3), a.T @ b)
  center, radius = rx.estimate_object(p_l, n_l, p_r, n_r)
  np.testing.assert_allclose(center[:2], mid + sol[:2], atol=2e-6)
  assert float(radius) == pytest.approx(max(sol[2], 0.0), abs=2e-6)


def test_estimate_object_nearly_parallel_normals_follow_the_regularised_fit():
  # Normals 1 mrad apart: |dn|^2 = 1e-6 is of the size of the Tikhonov terms (2 lam, and
  # lam |s|^2 / (2 + lam) with |s|^2 close to 4), so the fit's radius is theirs to set.
  lam, t = 1e-6, 1e-3
  u_l, u_r = np.array([0.0, 1.0]), np.array([math.sin(t), math.cos(t)])
  p_l, p_r = np.array([0.1005, 0.03, 0.0]), np.array([0.0995, -0.03, 0.0])
  mid = 0.5 * (p_l + p_r)[:2]
  a = np.array([[1, 0, -u_l[0]], [0, 1, -u_l[1]], [1, 0, -u_r[0]], [0, 1, -u_r[1]]])
  b = np.concatenate([p_l[:2] - mid, p_r[:2] - mid])
  sol = np.linalg.solve(a.T @ a + lam * np.eye(3), a.T @ b)
  center, radius = rx.estimate_object(p_l, [*u_l, 0.0], p_r, [*u_r, 0.0])
  assert 0.1 < sol[2] < 0.3  # the Tikhonov terms shrink the 0.97 m of the bare fit
  assert float(radius) == pytest.approx(sol[2], rel=1e-2)
  np.testing.assert_allclose(center[:2], mid + sol[:2], rtol=1e-2)


# --------------------------------------------------------------- antipodal


@pytest.mark.parametrize(
    "deg, expected", [(0.0, True), (10.0, True), (19.5, True), (20.5, False),
                      (-19.5, True), (-20.5, False), (90.0, False), (180.0, False)]
)
def test_is_antipodal_angle_threshold(deg, expected):
  n_l = np.array([0.0, -1.0, 0.0])  # left finger pushes toward -y
  t = math.radians(deg)
  minus_n_r = np.array([math.sin(t), -math.cos(t), 0.0])  # n_l rotated by deg
  assert bool(rx.is_antipodal(n_l, -minus_n_r, P)) is expected


def test_is_antipodal_ignores_z_and_scale_and_rejects_vertical():
  n_l = np.array([0.0, -0.5, 0.7])
  n_r = np.array([0.0, 2.0, -0.3])
  assert bool(rx.is_antipodal(n_l, n_r, P))
  assert not bool(rx.is_antipodal([0.0, 0.0, 1.0], [0.0, 0.0, -1.0], P))
  q = dataclasses.replace(P, gamma_a=math.radians(60.0))
  t = math.radians(45.0)
  n_r = np.array([-math.sin(t), math.cos(t), 0.0])
  assert not bool(rx.is_antipodal([0.0, -1.0, 0.0], n_r, P))
  assert bool(rx.is_antipodal([0.0, -1.0, 0.0], n_r, q))


def _turned(n, yaw):
  """n ``(..., 3)`` turned by yaw [rad] about z."""
  c, s = np.cos(yaw), np.sin(yaw)
  return np.stack([c * n[..., 0] - s * n[..., 1], s * n[..., 0] + c * n[..., 1], n[..., 2]], -1)


def test_is_antipodal_is_the_same_in_every_frame_at_every_length():
  # One batched call over yaws of the whole pair, the angle between n_l and -n_r and the two
  # normals' lengths: the verdict is |angle| < gamma_a (20 deg) whatever the frame or lengths.
  yaw, deg, s_l, s_r = (g.ravel() for g in np.meshgrid(
      np.radians([0.0, 37.0, 90.0, 143.0, 211.0, 300.0]),
      [0.0, 10.0, -10.0, 19.5, -19.5, 20.5, -20.5, 45.0, 120.0, 179.0],
      [1.0, 1e-4, 3.0], [1.0, 2.5e-4, 40.0], indexing="ij"))
  t = np.radians(deg)
  n_l = np.stack([np.zeros_like(t), -np.ones_like(t), 0.3 * np.ones_like(t)], -1)
  minus_n_r = np.stack([np.sin(t), -np.cos(t), -0.2 * np.ones_like(t)], -1)
  got = rx.is_antipodal(_turned(n_l, yaw) * s_l[:, None], -_turned(minus_n_r, yaw) * s_r[:, None],
                        P)
  assert got.shape == yaw.shape and got.dtype == jnp.bool_
  np.testing.assert_array_equal(np.asarray(got), np.abs(deg) < 20.0)


def test_is_antipodal_needs_a_horizontal_direction_on_both_sides():
  # Opposed pairs, one side of each row shortened to a horizontal part of the given length
  # (0 is vertical); 1e-6 is the threshold itself (its float32 square is float32(1e-12)) and
  # counts as no direction. One batch, so a guard summed over the batch would show.
  short = np.array([1.0, 0.0, 1e-6, 1e-7, 1e-5])
  tip = np.stack([short, np.zeros(5), np.ones(5)], -1)
  unit = np.tile([1.0, 0.0, 0.0], (5, 1))
  n_l = np.concatenate([tip, unit])
  n_r = -np.concatenate([unit, tip])
  got = np.asarray(rx.is_antipodal(n_l, n_r, P))
  np.testing.assert_array_equal(got, [True, False, False, False, True] * 2)
  for i in range(len(n_l)):  # row by row, the same
    assert bool(rx.is_antipodal(n_l[i], n_r[i], P)) == got[i]


def test_is_antipodal_is_strictly_below_gamma_a():
  # Perpendicular horizontal parts are exactly pi/2 apart in float32 (atan2(1, 0)).
  q = dataclasses.replace(P, gamma_a=math.pi / 2)
  assert not bool(rx.is_antipodal([1.0, 0.0, 0.0], [0.0, -1.0, 0.0], q))
  assert bool(rx.is_antipodal([1.0, 0.0, 0.0], [-0.001, -1.0, 0.0], q))


# ---------------------------------------------------------------- re-grasp


def test_regrasp_constants():
  assert (rx.REGRASP_PINCH_PULL, rx.REGRASP_PINCH_BACK, rx.REGRASP_POWER_WRAP) == (0, 1, 2)


@pytest.mark.parametrize(
    "x_obj, r_obj, x_l, x_r, expected",
    [
        (0.15, 0.05, 0.10, 0.12, rx.REGRASP_PINCH_PULL),  # beyond both
        (0.15, 0.01, 0.10, 0.12, rx.REGRASP_PINCH_PULL),  # radius irrelevant
        (0.05, 0.02, 0.10, 0.12, rx.REGRASP_PINCH_BACK),  # behind, small
        (0.05, 0.03, 0.10, 0.12, rx.REGRASP_POWER_WRAP),  # behind, r == r_power
        (0.05, 0.05, 0.10, 0.12, rx.REGRASP_POWER_WRAP),  # behind, large
        (0.11, 0.01, 0.10, 0.12, rx.REGRASP_POWER_WRAP),  # between the tips
        (0.10, 0.01, 0.10, 0.12, rx.REGRASP_POWER_WRAP),  # tie with a tip
        (0.12, 0.05, 0.10, 0.12, rx.REGRASP_POWER_WRAP),  # tie with a tip
        (0.12, 0.05, 0.12, 0.10, rx.REGRASP_POWER_WRAP),  # tie with the farther tip, tips swapped
        (0.10, 0.01, 0.12, 0.10, rx.REGRASP_POWER_WRAP),  # tie with the nearer tip, tips swapped
        (float("nan"), 0.01, 0.10, 0.12, rx.REGRASP_POWER_WRAP),
    ],
)
def test_plan_regrasp_cases(x_obj, r_obj, x_l, x_r, expected):
  code = rx.plan_regrasp(x_obj, r_obj, x_l, x_r, P)
  assert code.dtype == jnp.int32 and code.shape == ()
  assert int(code) == expected


@FAST
@given(any_float, any_float, any_float, any_float)
def test_plan_regrasp_always_one_valid_code(x_obj, r_obj, x_l, x_r):
  code = rx.plan_regrasp(x_obj, r_obj, x_l, x_r, P)
  assert code.dtype == jnp.int32
  assert int(code) in (0, 1, 2)


# ----------------------------------------------------------------- success


def test_grasp_success_each_condition_is_needed():
  ok = dict(v_tip_l=0.1, v_tip_r=0.1, f_z_l=-1.0, f_z_r=1.0, d_palm=0.05)
  assert bool(rx.grasp_success(**ok, params=P))
  for key, bad in [("v_tip_l", 0.2), ("v_tip_r", 0.3), ("f_z_l", 0.5),
                   ("f_z_r", -0.4), ("d_palm", 0.09)]:
    assert not bool(rx.grasp_success(**{**ok, key: bad}, params=P)), key
  # each threshold is strict, on either finger: exactly at it fails
  f32 = np.float32
  for key, at in [("v_tip_l", f32(P.gamma_v)), ("v_tip_r", f32(P.gamma_v)),
                  ("f_z_l", f32(P.gamma_f)), ("f_z_r", -f32(P.gamma_f)), ("d_palm", f32(P.d_far))]:
    assert not bool(rx.grasp_success(**{**ok, key: at}, params=P)), key


# ---------------------------------------------------- batching, jit, vmap


def _batch_inputs(key=0, shape=(4, 5)):
  rng = np.random.default_rng(key)
  return dict(
      d=rng.uniform(0.0, 0.12, shape + (7,)).astype(np.float32),
      q=rng.uniform(-0.5, 1.6, shape + (2,)).astype(np.float32),
      p=rng.uniform(-0.1, 0.2, shape + (2, 3)).astype(np.float32),
      n=rng.normal(size=shape + (2, 3)).astype(np.float32),
      x=rng.uniform(0.0, 0.2, shape + (4,)).astype(np.float32),
      v=rng.uniform(0.0, 0.4, shape + (2,)).astype(np.float32),
      f=rng.uniform(-2.0, 2.0, shape + (2,)).astype(np.float32),
  )


def _all_outputs(b, params):
  d = b["d"]
  center, radius = rx.estimate_object(b["p"][..., 0, :], b["n"][..., 0, :],
                                      b["p"][..., 1, :], b["n"][..., 1, :])
  trig = rx.grasp_triggers(d, b["q"][..., 0], b["q"][..., 1], params)
  return dict(
      force=rx.potential_field_force(d[..., 0], d[..., 1], d[..., 2], params),
      triggers=jnp.stack(trig, -1),
      go=rx.trigger_grasp(*trig, d[..., rx.D_PALM] < 0.02),
      tip=rx.tip_angle(b["n"][..., 0, :2], 1.0),
      center=center,
      radius=radius,
      antipodal=rx.is_antipodal(b["n"][..., 0, :], b["n"][..., 1, :], params),
      plan=rx.plan_regrasp(b["x"][..., 0], b["x"][..., 1] * 0.3, b["x"][..., 2],
                           b["x"][..., 3], params),
      success=rx.grasp_success(b["v"][..., 0], b["v"][..., 1], b["f"][..., 0],
                               b["f"][..., 1], d[..., rx.D_PALM], params),
  )


EXPECTED = dict(
    force=((4, 5, 3), np.float32), triggers=((4, 5, 4), np.bool_),
    go=((4, 5), np.bool_), tip=((4, 5), np.float32), center=((4, 5, 3), np.float32),
    radius=((4, 5), np.float32), antipodal=((4, 5), np.bool_),
    plan=((4, 5), np.int32), success=((4, 5), np.bool_),
)


def test_batch_shapes_dtypes_and_agreement_with_scalar_calls():
  b = _batch_inputs()
  out = _all_outputs(b, P)
  for k, (shape, dtype) in EXPECTED.items():
    assert out[k].shape == shape and out[k].dtype == dtype, k
  # Element (2, 3) of the batch equals the unbatched call on that element.
  one = _all_outputs(jax.tree_util.tree_map(lambda a: a[2, 3], b), P)
  for k in EXPECTED:
    np.testing.assert_allclose(np.asarray(out[k])[2, 3], one[k], atol=1e-6,
                               err_msg=k)


def test_scalar_inputs_broadcast_against_batch():
  d_in = np.linspace(0.0, 0.12, 20, dtype=np.float32).reshape(4, 5)
  f = rx.potential_field_force(0.05, 1.0, d_in, P)
  assert f.shape == (4, 5, 3)
  np.testing.assert_allclose(f[..., 0], 20 * (0.05 - 0.09), atol=1e-6)
  np.testing.assert_array_equal(f[..., 1], 0.0)
  near, far, tips, occ = rx.grasp_triggers(_d(D_PALM=0.03), d_in, 0.0, P)
  assert near.shape == far.shape == tips.shape == occ.shape == (4, 5)
  assert bool(near.all()) and not bool(occ.any())


def test_jit_matches_eager():
  b = _batch_inputs(key=1)
  eager = _all_outputs(b, P)
  jitted = jax.jit(_all_outputs)(b, P)
  for k in EXPECTED:
    np.testing.assert_allclose(eager[k], jitted[k], atol=1e-6, err_msg=k)
    assert jitted[k].dtype == EXPECTED[k][1]


def test_vmap_over_inputs_matches_batched_call():
  b = _batch_inputs(key=2)
  batched = _all_outputs(b, P)
  mapped = jax.vmap(jax.vmap(_all_outputs, in_axes=(0, None)), in_axes=(0, None))(b, P)
  for k in EXPECTED:
    np.testing.assert_allclose(batched[k], mapped[k], atol=1e-6, err_msg=k)


def test_vmap_over_params_sweep():
  k_in = jnp.array([6.0, 12.0, 24.0])
  d_des = jnp.array([0.03, 0.06, 0.08])
  sweep = dataclasses.replace(
      jax.tree_util.tree_map(lambda x: jnp.full(3, x, jnp.float32), P),
      k_in=k_in, d_des_in=d_des,
  )
  f = jax.vmap(lambda p: rx.potential_field_force(1.0, 1.0, 0.085, p))(sweep)
  assert f.shape == (3, 3)
  np.testing.assert_allclose(f[:, 2], k_in * (0.085 - d_des), rtol=1e-5)
  codes = jax.jit(jax.vmap(lambda p: rx.plan_regrasp(0.0, 0.02, 0.1, 0.1, p)))(
      dataclasses.replace(sweep, r_power=jnp.array([0.01, 0.03, 0.05]))
  )
  np.testing.assert_array_equal(codes, [2, 1, 1])
