"""The gripper's sensors, as pure JAX functions of kinematic state.

Two sensors, as on the real hand (paper, Section III):

* **Proximity** (time of flight): the 7-vector of eq. 2,
  ``d = [d_l_out, d_l_forward, d_l_in, d_palm, d_r_in, d_r_forward, d_r_out]``, distances in
  metres from each fingertip's surface along its outward, forward and inward directions and from
  the palm forward. A ray that hits nothing within ``SensorParams.range`` reads the range (the
  real sensors cut off at 0.255 m and report a miss as 255 mm). MJX's own ray casts skip
  cylinders, so the rays are cast here, analytically, against the object and the table.
* **Contact**, per fingertip: the force the tip applies to the object in the tip's local contact
  frame, ``[F_x, F_y, F_z]`` in newtons with z the outward surface normal of the sphere at the
  contact (so F_z >= 0 when pressing) and x, y the shear, and the contact location as two
  angles on the sphere: ``theta``, the azimuth in the fingertip's horizontal plane from its
  forward axis toward the other finger, and ``phi``, the elevation above that plane.

Both are computed from a ``Kinematics`` record that either engine can fill: site and object
poses and the raw MuJoCo contact-sensor values. ``sample`` adds the 200 Hz zero-order hold,
optional Gaussian noise and optional latency.

Frames: everything the controllers see is in the gripper (palm) frame, x from the palm toward the
fingertips, y toward the left finger, z up. The gripper stays level, so the gripper frame is the
world frame translated to the palm.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_reflex.sim.objects import frustum_com
from mjx_reflex.sim.scene import Scene

# The real sensors' cut-off (shared/notes/platform-facts.md).
TOF_RANGE = 0.255


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SensorParams:
  """Sensor model parameters (array leaves, so they can be vmapped).

  Attributes:
    range: proximity saturation distance, m.
    resolution_d: proximity reading step, m (the real time-of-flight sensors report whole
      millimetres); 0 reads exact distances.
    noise_d: standard deviation of Gaussian noise on each distance, m.
    noise_f: standard deviation of Gaussian noise on each force component, N.
    latency: delay between a sample's measurement and its delivery to the controller, s (at
      most ``Timing.max_latency``).
    fov: full cone angle of every proximity sensor, rad. The paper says only that the fingertip
      and palm sensors are time-of-flight sensors; parts of the class the lab uses (VL6180X,
      VL53L0X) have a field of view of about 25 deg and report the nearest return within it.
      With ``rays`` 1 the sensor is an exact line along its axis and ``fov`` is not used.
    rays: rays cast per sensor (static: it shapes the program): 1, the line along the axis; N >
      1, the axis and N - 1 rays evenly around it on the cone of half-angle fov / 2; the reading
      is the nearest hit of any of them.
  """

  range: float = TOF_RANGE
  resolution_d: float = 0.001
  noise_d: float = 0.0
  noise_f: float = 0.0
  latency: float = 0.0
  fov: float = 0.4363  # 25 deg
  rays: int = dataclasses.field(default=1, metadata=dict(static=True))

  def check(self, max_latency: float) -> None:
    """Raise ValueError for values no sensor can have (host-side, concrete values)."""
    for f in dataclasses.fields(self):
      v = getattr(self, f.name)
      if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
        raise ValueError(f"sensors.{f.name} must be a finite number >= 0, got {v!r}")
    if not (isinstance(self.rays, int) and 1 <= self.rays <= 64):
      raise ValueError(f"sensors.rays must be a whole number of rays from 1 to 64, got "
                       f"{self.rays!r}")
    if self.fov >= math.pi:
      raise ValueError(f"sensors.fov is the cone's full angle and must be below pi rad, got "
                       f"{self.fov}")
    if self.range < MIN_RANGE:
      raise ValueError(f"sensors.range must be at least {MIN_RANGE} m (the reflexes' largest "
                       f"threshold is 0.09 m), got {self.range}")
    if self.resolution_d > 0.01:
      raise ValueError(f"sensors.resolution_d must be at most 0.01 m, got {self.resolution_d}")
    if self.latency > max_latency + 1e-9:
      raise ValueError(f"sensors.latency {self.latency} s exceeds timing.max_latency "
                       f"{max_latency} s; raise [timing] max_latency")


MIN_RANGE = 0.15


class Kinematics(NamedTuple):
  """What an engine reports after a physics step; single rollout (add a batch axis with vmap).

  Attributes:
    time: (), s.
    qpos: (nq,), qvel: (nv,).
    site_xpos: (nsite, 3) world positions; site_xmat: (nsite, 9) row-major rotation matrices.
    obj_pos: (3,) the grasped object's body origin; obj_mat: (9,) its rotation.
    sensordata: (nsensordata,) MuJoCo's sensor values (the fingertip contact sensors).
    nb_pos: (K, 3), nb_mat: (K, 9): the same for each neighbour of a shelf scene (K may be 0).
  """

  time: jax.Array
  qpos: jax.Array
  qvel: jax.Array
  site_xpos: jax.Array
  site_xmat: jax.Array
  obj_pos: jax.Array
  obj_mat: jax.Array
  sensordata: jax.Array
  nb_pos: jax.Array
  nb_mat: jax.Array


def kinematics_of(scene: Scene, d) -> Kinematics:
  """The ``Kinematics`` of one simulation, from a C MuJoCo ``MjData`` or an MJX ``Data`` (their
  fields share names). The object's pose is its body frame's, not its geom's: MuJoCo turns a
  mesh geom to the mesh's principal axes."""
  f32 = lambda a: jnp.asarray(a, jnp.float32)
  b, nb = scene.object_body, scene.neighbour_body
  return Kinematics(time=f32(d.time), qpos=f32(d.qpos), qvel=f32(d.qvel),
                    site_xpos=f32(d.site_xpos), site_xmat=f32(d.site_xmat).reshape(-1, 9),
                    obj_pos=f32(d.xpos[b]), obj_mat=f32(d.xmat[b]).reshape(9),
                    sensordata=f32(d.sensordata), nb_pos=f32(d.xpos[nb]).reshape(-1, 3),
                    nb_mat=f32(d.xmat[nb]).reshape(-1, 9))


class Reading(NamedTuple):
  """One sample of every sensor, gripper frame.

  Attributes:
    d: (7,) proximity distances, m, eq. 2 order.
    force: (2, 3) per tip [F_x, F_y, F_z], N.
    theta, phi: (2,) contact location angles, rad (0 where there is no contact).
    contact: (2,) bool, the tip touches the object.
  """

  d: jax.Array
  force: jax.Array
  theta: jax.Array
  phi: jax.Array
  contact: jax.Array


# ----------------------------------------------------------------------------- ray casts
# Each returns the distance t >= 0 along the unit direction v from p to the first hit, or +inf.
# An origin inside a solid reads 0.

_INF = jnp.inf


def ray_sphere(p, v, center, radius):
  """Ray against a sphere. p, v, center: (..., 3); radius: (...)."""
  oc = p - center
  b = jnp.sum(oc * v, -1)
  c = jnp.sum(oc * oc, -1) - radius**2
  disc = b * b - c
  sq = jnp.sqrt(jnp.maximum(disc, 0.0))
  t0 = -b - sq
  t1 = -b + sq
  t = jnp.where(t0 >= 0, t0, jnp.where(t1 >= 0, 0.0, _INF))  # t1 >= 0 > t0: origin inside
  return jnp.where(disc >= 0, t, _INF)


def ray_cylinder(p, v, center, mat, radius, half_height):
  """Ray against a closed cylinder whose axis is the third column of ``mat`` (3, 3)."""
  # into the cylinder's frame
  lp = (p - center) @ mat
  lv = v @ mat
  a = lv[..., 0] ** 2 + lv[..., 1] ** 2
  b = lp[..., 0] * lv[..., 0] + lp[..., 1] * lv[..., 1]
  c = lp[..., 0] ** 2 + lp[..., 1] ** 2 - radius**2
  disc = b * b - a * c
  safe_a = jnp.where(a > 1e-12, a, 1.0)
  sq = jnp.sqrt(jnp.maximum(disc, 0.0))
  t_side = (-b - sq) / safe_a
  z_side = lp[..., 2] + t_side * lv[..., 2]
  side_ok = (a > 1e-12) & (disc >= 0) & (t_side >= 0) & (jnp.abs(z_side) <= half_height)
  t_side = jnp.where(side_ok, t_side, _INF)
  # caps
  safe_vz = jnp.where(jnp.abs(lv[..., 2]) > 1e-12, lv[..., 2], 1.0)
  hits = []
  for zc in (half_height, -half_height):
    t = (zc - lp[..., 2]) / safe_vz
    x = lp[..., 0] + t * lv[..., 0]
    y = lp[..., 1] + t * lv[..., 1]
    ok = (jnp.abs(lv[..., 2]) > 1e-12) & (t >= 0) & (x * x + y * y <= radius**2)
    hits.append(jnp.where(ok, t, _INF))
  inside = (c <= 0) & (jnp.abs(lp[..., 2]) <= half_height)
  return jnp.where(inside, 0.0, jnp.minimum(t_side, jnp.minimum(*hits)))


def ray_box(p, v, center, mat, half_sizes):
  """Ray against a box with half-sizes (3,) in the frame ``mat`` (slab method)."""
  lp = (p - center) @ mat
  lv = v @ mat
  safe = jnp.where(jnp.abs(lv) > 1e-12, lv, 1e-12)
  t1 = (-half_sizes - lp) / safe
  t2 = (half_sizes - lp) / safe
  # a direction parallel to a slab: inside it the slab never bounds the ray, outside it never hits
  parallel = jnp.abs(lv) <= 1e-12
  in_slab = jnp.abs(lp) <= half_sizes
  tmin_i = jnp.where(parallel, jnp.where(in_slab, -_INF, _INF), jnp.minimum(t1, t2))
  tmax_i = jnp.where(parallel, jnp.where(in_slab, _INF, -_INF), jnp.maximum(t1, t2))
  tmin = jnp.max(tmin_i, -1)
  tmax = jnp.min(tmax_i, -1)
  hit = (tmax >= tmin) & (tmax >= 0)
  return jnp.where(hit, jnp.maximum(tmin, 0.0), _INF)


def ray_frustum(p, v, center, mat, r_bottom, r_top, z_bottom, z_top):
  """Ray against a closed frustum whose axis is the third column of ``mat`` (3, 3): radius
  ``r_bottom`` at height ``z_bottom`` and ``r_top`` at ``z_top`` above ``center`` (the round
  frustum, which the scene's polygonal mesh approximates)."""
  lp = (p - center) @ mat
  lv = v @ mat
  k = (r_top - r_bottom) / (z_top - z_bottom)  # radius gained per metre of height
  w = r_bottom - k * z_bottom  # the side's radius at z is w + k z
  rz = w + k * lp[..., 2]
  # |xy(t)|^2 = (w + k z(t))^2: a t^2 + 2 b t + c = 0
  a = lv[..., 0] ** 2 + lv[..., 1] ** 2 - (k * lv[..., 2]) ** 2
  b = lp[..., 0] * lv[..., 0] + lp[..., 1] * lv[..., 1] - k * lv[..., 2] * rz
  c = lp[..., 0] ** 2 + lp[..., 1] ** 2 - rz ** 2
  disc = b * b - a * c
  sq = jnp.sqrt(jnp.maximum(disc, 0.0))
  quad = jnp.abs(a) > 1e-12
  safe_a = jnp.where(quad, a, 1.0)
  safe_b = jnp.where(jnp.abs(b) > 1e-12, b, 1.0)
  roots = [jnp.where(quad, (-b - sq) / safe_a, -c / (2 * safe_b)),
           jnp.where(quad, (-b + sq) / safe_a, _INF)]
  sides = []
  for t in roots:
    z = lp[..., 2] + t * lv[..., 2]
    ok = (disc >= 0) & (t >= 0) & (z >= z_bottom) & (z <= z_top) & (w + k * z >= 0)
    sides.append(jnp.where(ok, t, _INF))
  safe_vz = jnp.where(jnp.abs(lv[..., 2]) > 1e-12, lv[..., 2], 1.0)
  caps = []
  for zc, rc in ((z_top, r_top), (z_bottom, r_bottom)):
    t = (zc - lp[..., 2]) / safe_vz
    x = lp[..., 0] + t * lv[..., 0]
    y = lp[..., 1] + t * lv[..., 1]
    ok = (jnp.abs(lv[..., 2]) > 1e-12) & (t >= 0) & (x * x + y * y <= rc ** 2)
    caps.append(jnp.where(ok, t, _INF))
  inside = (c <= 0) & (lp[..., 2] >= z_bottom) & (lp[..., 2] <= z_top)
  hit = jnp.minimum(jnp.minimum(*sides), jnp.minimum(*caps))
  return jnp.where(inside, 0.0, hit)


def ray_plane_z0(p, v):
  """Ray against the table top, the plane z = 0, seen from above."""
  safe = jnp.where(v[..., 2] < -1e-12, v[..., 2], -1.0)
  t = -p[..., 2] / safe
  return jnp.where((v[..., 2] < -1e-12) & (p[..., 2] >= 0), t, _INF)


def ray_object(shape: str, size, p, v, obj_pos, obj_mat):
  """Ray against the object of static ``shape`` with MuJoCo ``size`` (3,); obj_mat (3, 3)."""
  if shape == "sphere":
    return ray_sphere(p, v, obj_pos, size[0])
  if shape == "cylinder":
    return ray_cylinder(p, v, obj_pos, obj_mat, size[0], size[1])
  if shape == "box":
    return ray_box(p, v, obj_pos, obj_mat, jnp.asarray(size))
  if shape == "frustum":  # size: (bottom radius, top radius, half height); origin at the COM
    zb = -frustum_com(size[0], size[1], 2 * size[2])
    return ray_frustum(p, v, obj_pos, obj_mat, size[0], size[1], zb, zb + 2 * size[2])
  raise ValueError(f"the proximity model has no ray cast for shape {shape!r}")


# ----------------------------------------------------------------------------- the sensors


class SensorModel(NamedTuple):
  """Static facts the sensor functions need, resolved from a ``Scene`` (host-side numbers)."""

  shape: str
  size: tuple
  tip_sites: tuple
  palm_site: int
  tip_radius: float
  side: tuple
  contact_adr: tuple  # left and right tip on the grasped object, then on each neighbour
  palm_origin: tuple
  wrist_qpos: tuple
  neighbours: tuple = ()  # (shape, size) of each neighbour

  @classmethod
  def from_scene(cls, scene: Scene) -> "SensorModel":
    return cls(
        shape=scene.obj.shape,
        size=tuple(float(s) for s in scene.obj.mujoco_size),
        tip_sites=tuple(int(i) for i in scene.tip_sites),
        palm_site=int(scene.palm_site),
        tip_radius=float(scene.fingers.tip_radius),
        side=tuple(float(s) for s in scene.fingers.side),
        contact_adr=tuple(int(a) for a in scene.contact_adr),
        palm_origin=tuple(float(x) for x in scene.palm_origin),
        wrist_qpos=tuple(int(i) for i in scene.wrist_qpos),
        neighbours=tuple((o.shape, tuple(float(x) for x in o.mujoco_size))
                         for o in scene.neighbours),
    )


def tip_frames(sm: SensorModel, kin: Kinematics):
  """Fingertip centres and sensing directions, world frame.

  Returns:
    centre (2, 3), e_forward (2, 3), e_in (2, 3), up (2, 3) unit vectors.
  """
  idx = jnp.array(sm.tip_sites)
  centre = kin.site_xpos[idx]
  mats = kin.site_xmat[idx].reshape(2, 3, 3)
  side = jnp.array(sm.side)[:, None]
  e_forward = mats[:, :, 0]
  # inward is toward the other finger: -y of the left tip's frame, +y of the right's
  e_in = -side * mats[:, :, 1]
  up = mats[:, :, 2]
  return centre, e_forward, e_in, up


def cone(dirs: jax.Array, ups: jax.Array, fov, rays: int) -> jax.Array:
  """The ``rays`` directions (7, rays, 3) of each sensor's cone: its axis ``dirs`` (7, 3) first,
  then ``rays - 1`` directions at half-angle fov / 2 around it, evenly spaced from ``ups``
  (7, 3), a unit vector across each axis."""
  if rays == 1:
    return dirs[:, None]
  across = jnp.cross(dirs, ups)
  ang = 2 * jnp.pi * jnp.arange(rays - 1) / (rays - 1)
  ring = (jnp.cos(fov / 2) * dirs[:, None] + jnp.sin(fov / 2) * (
      jnp.cos(ang)[None, :, None] * ups[:, None] + jnp.sin(ang)[None, :, None] * across[:, None]))
  return jnp.concatenate([dirs[:, None], ring], 1)


def proximity(sm: SensorModel, kin: Kinematics, range_: float | jax.Array = TOF_RANGE,
              fov: float | jax.Array = 0.0, rays: int = 1) -> jax.Array:
  """The 7 proximity distances of eq. 2, m, saturated at ``range_``: each the nearest hit of its
  sensor's ``rays`` rays within the cone of full angle ``fov`` (``cone``). Returns (7,)."""
  centre, e_fwd, e_in, up = tip_frames(sm, kin)
  palm_p = kin.site_xpos[sm.palm_site]
  palm_mat = kin.site_xmat[sm.palm_site].reshape(3, 3)
  palm_v = palm_mat[:, 0]
  r = sm.tip_radius
  # order of eq. 2: l_out, l_forward, l_in, palm, r_in, r_forward, r_out
  axes = jnp.stack([-e_in[0], e_fwd[0], e_in[0], palm_v, e_in[1], e_fwd[1], -e_in[1]])
  ups = jnp.stack([up[0], up[0], up[0], palm_mat[:, 2], up[1], up[1], up[1]])
  tip_of = (0, 0, 0, None, 1, 1, 1)
  # every ray of a sensor leaves from the same point: the tip's surface on the axis, or the palm
  origins = jnp.stack([
      palm_p if k is None else centre[k] + r * axes[i] for i, k in enumerate(tip_of)
  ])[:, None]
  dirs = cone(axes, ups, fov, rays)
  origins = jnp.broadcast_to(origins, dirs.shape)
  obj_mat = kin.obj_mat.reshape(3, 3)
  t = ray_object(sm.shape, sm.size, origins, dirs, kin.obj_pos, obj_mat)
  for k, (shape, size) in enumerate(sm.neighbours):  # a sensor cannot tell its objects apart
    t = jnp.minimum(t, ray_object(shape, size, origins, dirs, kin.nb_pos[k],
                                  kin.nb_mat[k].reshape(3, 3)))
  t = jnp.minimum(t, ray_plane_z0(origins, dirs))
  return jnp.minimum(jnp.min(t, -1), range_)


def contact_world(sm: SensorModel, kin: Kinematics):
  """Each fingertip's contact in the world frame, from MuJoCo's contact sensors.

  A tip that touches several objects of a shelf scene (the grasped one and neighbours) feels
  their net force, located at the strongest contact: the real sensor cannot tell them apart.

  Returns:
    pos (2, 3) contact points, m; force (2, 3) the force the tip applies, N (zero without
    contact); found (2,) bool.
  """
  centre, e_fwd, _, _ = tip_frames(sm, kin)
  adr = jnp.array(sm.contact_adr).reshape(-1, 2)  # (objects, tips)
  raw = jax.vmap(jax.vmap(lambda a: jax.lax.dynamic_slice(kin.sensordata, (a,), (13,))))(adr)
  found = raw[..., 0] > 0
  f_frame, pos, normal, tangent = raw[..., 1:4], raw[..., 4:7], raw[..., 7:10], raw[..., 10:13]
  bitangent = jnp.cross(normal, tangent)
  f_world = (f_frame[..., 0:1] * normal + f_frame[..., 1:2] * tangent
             + f_frame[..., 2:3] * bitangent)
  # The engines disagree on which way a contact frame faces (C MuJoCo orients it from geom1 to
  # geom2, MJX by geom type order). The normal force is always a push, so orient the force by
  # making it push away from the fingertip's centre.
  rel = pos - centre
  dist = jnp.linalg.norm(rel, axis=-1, keepdims=True)
  z_c = jnp.where(dist > 1e-9, rel / jnp.maximum(dist, 1e-9), e_fwd)
  sign = jnp.where(jnp.sum(f_world * z_c, -1, keepdims=True) < 0, -1.0, 1.0)
  f_world = jnp.where(found[..., None], sign * f_world, 0.0)
  if adr.shape[0] == 1:  # one object: its sensors as they are
    return pos[0], f_world[0], found[0]
  strongest = jnp.argmax(jnp.where(found, jnp.linalg.norm(f_world, axis=-1), -1.0), axis=0)
  pos = jnp.take_along_axis(pos, strongest[None, :, None], 0)[0]
  return pos, f_world.sum(0), found.any(0)


def contact(sm: SensorModel, kin: Kinematics):
  """Fingertip contact readings from MuJoCo's contact sensors.

  Returns:
    force (2, 3) [F_x, F_y, F_z] N in the tip's contact frame, theta (2,), phi (2,) rad,
    touching (2,) bool.
  """
  centre, e_fwd, e_in, up = tip_frames(sm, kin)
  pos, f_world, found = contact_world(sm, kin)
  rel = pos - centre
  dist = jnp.linalg.norm(rel, axis=-1, keepdims=True)
  z_c = jnp.where(dist > 1e-9, rel / jnp.maximum(dist, 1e-9), e_fwd)
  # contact frame: z the outward normal, x the horizontal tangent, y completing it
  x_c = jnp.cross(up, z_c)
  x_norm = jnp.linalg.norm(x_c, axis=-1, keepdims=True)
  x_c = jnp.where(x_norm > 1e-6, x_c / jnp.maximum(x_norm, 1e-6), e_fwd)
  y_c = jnp.cross(z_c, x_c)
  force = jnp.stack([jnp.sum(f_world * x_c, -1), jnp.sum(f_world * y_c, -1),
                     jnp.sum(f_world * z_c, -1)], -1)
  theta = jnp.arctan2(jnp.sum(z_c * e_in, -1), jnp.sum(z_c * e_fwd, -1))
  phi = jnp.arcsin(jnp.clip(jnp.sum(z_c * up, -1), -1.0, 1.0))
  zero = jnp.zeros_like(theta)
  return (jnp.where(found[:, None], force, 0.0), jnp.where(found, theta, zero),
          jnp.where(found, phi, zero), found)


def read(sm: SensorModel, kin: Kinematics, params: SensorParams) -> Reading:
  """One noiseless sample of every sensor."""
  force, theta, phi, found = contact(sm, kin)
  return Reading(d=proximity(sm, kin, params.range, params.fov, params.rays), force=force, theta=theta, phi=phi,
                 contact=found)


class SensorState(NamedTuple):
  """Zero-order hold and latency buffer of the sensors (single rollout).

  Attributes:
    held: the reading the controller currently sees.
    buffer: a ring of the last measured samples (each field with a leading axis of
      ``Timing.sensor_buffer``).
    stamp: (buffer,) the time each buffered sample was measured, s (-inf: before the rollout).
    slot: () int32 index of the newest sample in the ring.
    next_time: when the next sample is due, s.
  """

  held: Reading
  buffer: Reading
  stamp: jax.Array
  slot: jax.Array
  next_time: jax.Array


def init_sensor_state(reading: Reading, size: int = 2) -> SensorState:
  """Sensors whose every buffered sample is ``reading``, measured before the rollout began."""
  buf = jax.tree.map(lambda x: jnp.repeat(x[None], size, axis=0), reading)
  return SensorState(held=reading, buffer=buf, stamp=jnp.full(size, -jnp.inf, jnp.float32),
                     slot=jnp.int32(0), next_time=jnp.float32(0.0))


def measure(sm: SensorModel, kin: Kinematics, params: SensorParams, key: jax.Array) -> Reading:
  """One sample as the sensors report it: noise added, distances in whole resolution steps."""
  fresh = read(sm, kin, params)
  kd, kf = jax.random.split(key)
  d = fresh.d + params.noise_d * jax.random.normal(kd, fresh.d.shape)
  step = jnp.where(params.resolution_d > 0, params.resolution_d, 1.0)
  d = jnp.where(params.resolution_d > 0, jnp.round(d / step) * step, d)
  force = fresh.force + params.noise_f * jax.random.normal(kf, fresh.force.shape) * (
      fresh.contact[:, None])
  return fresh._replace(d=jnp.clip(d, 0.0, params.range), force=force)


def sample(state: SensorState, sm: SensorModel, kin: Kinematics, params: SensorParams,
           period: float, key: jax.Array) -> SensorState:
  """Advance the sensors to time ``kin.time``.

  A sample is measured when one is due (every ``period`` s; the caller's ticks set when that
  happens), and each sample reaches the controller ``params.latency`` s after it was measured:
  the controller holds the newest sample measured at or before ``time - latency``, so a reading
  changes only when a delayed sample arrives, and none is dropped while the ring holds
  ``latency / period`` samples.
  """
  t = kin.time
  due = t >= state.next_time - 1e-6
  size = state.stamp.shape[0]
  slot = jnp.where(due, (state.slot + 1) % size, state.slot)
  fresh = measure(sm, kin, params, key)
  buffer = jax.tree.map(lambda b, x: jnp.where(due, b.at[slot].set(x), b), state.buffer, fresh)
  stamp = jnp.where(due, state.stamp.at[slot].set(t), state.stamp)
  arrived = stamp <= t - params.latency + 1e-6
  newest = jnp.argmax(jnp.where(arrived, stamp, -jnp.inf))
  held = jax.tree.map(lambda b, h: jnp.where(jnp.any(arrived), b[newest], h), buffer, state.held)
  next_time = jnp.where(due, state.next_time + period, state.next_time)
  return SensorState(held=held, buffer=buffer, stamp=stamp, slot=slot, next_time=next_time)


def palm_position(sm: SensorModel, qpos: jax.Array) -> jax.Array:
  """World position of the palm origin (the gripper frame's origin), (3,)."""
  return jnp.array(sm.palm_origin) + qpos[jnp.array(sm.wrist_qpos)]
