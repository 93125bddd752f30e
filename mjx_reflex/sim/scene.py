"""The simulated platform: the MJCF scene with its object, and the static facts read back from it.

``build_scene`` runs once on the host. It loads ``sim/assets/scene.xml`` (which includes
``sim/assets/gripper.xml``), adds the object from its data entry, writes the platform parameters
(``HandParams``) and the timing into the model, places the wrist, compiles with C MuJoCo and
resolves every name the traced code needs into an index. What it returns (``Scene``) holds only
static things; everything that changes during a rollout lives in the engines' state.

World layout: the table top is the plane z = 0. The object's nominal position is the world origin
(on the table). The wrist's slide joints read zero when the palm is at the nominal grasp pose, with
the nominal object centre at ``Task.x_grasp`` ahead of the palm, so the wrist target of the
approach is simply 0.

Contact parameters: every gripper geom has priority 2, the object 1 and the table 0, so that a
contact takes the parameters of its higher-priority geom: the hand's for gripper-object contacts,
the object's for object-table contacts.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from typing import NamedTuple

import mujoco
import numpy as np

from mjx_reflex.sim.objects import ObjectSpec, check_solimp, check_solref, get_object

ASSETS = pathlib.Path(__file__).parent / "assets"

# Joint, actuator and site names in the order the code uses them. Fingers: left then right, each
# (tilt, mcp, pip, dip).
FINGER_JOINTS = ("l_tilt", "l_mcp", "l_pip", "l_dip", "r_tilt", "r_mcp", "r_pip", "r_dip")
WRIST_JOINTS = ("wrist_x", "wrist_y", "wrist_z")
ACTUATORS = WRIST_JOINTS + FINGER_JOINTS
TIP_SITES = ("l_tip", "r_tip")
TIP_GEOMS = ("l_tip", "r_tip")
LINK_GEOMS = ("palm_front", "l_prox", "l_mid", "l_dist", "r_prox", "r_mid", "r_dist")
# Half-height of the band around the fingertips' height in which gripper geoms touch an upright
# object (the largest gripper geom radius, the palm's 12 mm, plus 3 mm for tilt): it must lie on
# the collision proxy's straight side.
PROXY_BAND = 0.015
# A horizon long enough for the slowest rollout, beyond approach, t_fail, lift, transport, hold
HORIZON_MARGIN = 0.3
# Where a neighbour waits while it is not on the table in front of the hand (a shelf's object
# already picked, or a one-object rollout of a shelf scene): this far behind the nominal object
# position, 1 m apart, out of every sensor's range and behind the camera
PARK_X = -10.0
# the friction cones a scene can have (Timing.cone)
CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}


def _finite(owner: str, obj) -> None:
  """Refuse NaN and infinity in every numeric field of a parameter dataclass, by name."""
  for f in dataclasses.fields(obj):
    value = getattr(obj, f.name)
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
      if isinstance(v, (int, float)) and not isinstance(v, bool) and not math.isfinite(v):
        raise ValueError(f"{owner}.{f.name} must be a finite number, got {value!r}")


@dataclasses.dataclass(frozen=True)
class Timing:
  """Rates of the simulation, all in seconds.

  Attributes:
    dt: physics timestep (1 kHz: the arm's joint loops on the real robot run at 1 kHz).
    control_substeps: physics steps per control tick; 3 gives 333 Hz, the paper's "roughly 300 Hz"
      command rate. Commands are held between ticks (zero-order hold) and the joint law runs
      every physics step.
    sensor_period: proximity and contact sampling period (200 Hz on the real sensors). Samples
      are taken at the first control tick at or after each sample instant; a period shorter
      than a control tick gives a fresh sample at every tick.
    max_latency: the largest sensor latency (``SensorParams.latency``) a rollout can hold, s:
      it sizes the sensors' delay buffer.
    horizon: rollout length, s; None: long enough for the task (approach, ``t_fail`` of
      grasping, lift, transport and the hold at the place position, plus ``HORIZON_MARGIN``).
    solver_iterations, ls_iterations: Newton solver and line-search iteration caps (MJX).
    c_solver_iterations: the same caps for the C MuJoCo engine. With elliptic cones and 8
      iterations C MuJoCo's solver stops short on the pinch contacts (a fingertip sinks 8 mm into
      the cup and squeezes it out) where MJX's converges; at 50 the engines agree on the checked
      cells (BENCHMARKS.md, "Run-to-run, batch-shape and engine variation"). C MuJoCo stops early
      once converged, so the cap costs little.
    cone: the friction cone, "elliptic" (the lab's model) or "pyramidal" (about half the
      scatter operations of an MJX step on a GPU; what it does to the areas: BENCHMARKS.md,
      "The physics levers (C engine)").
    impratio: the ratio of frictional to normal constraint impedance (elliptic cones), >= 1.
  """

  dt: float = 0.001
  control_substeps: int = 3
  sensor_period: float = 0.005
  max_latency: float = 0.1
  horizon: float | None = None
  solver_iterations: int = 8
  ls_iterations: int = 8
  c_solver_iterations: int = 50
  cone: str = "elliptic"
  impratio: float = 10.0

  def __post_init__(self):
    _finite("timing", self)
    if self.cone not in CONES:
      raise ValueError(f"timing.cone must be one of {tuple(CONES)}, got {self.cone!r}")
    if not self.impratio >= 1:
      raise ValueError(f"timing.impratio must be >= 1, got {self.impratio}")
    if not (0 < self.dt <= 0.002):
      raise ValueError(f"timing.dt must be in (0, 0.002] s (physics at 500 Hz or faster), got {self.dt}")
    if self.control_substeps < 1:
      raise ValueError(f"timing.control_substeps must be >= 1, got {self.control_substeps}")
    if self.sensor_period <= 0:
      raise ValueError(f"timing.sensor_period must be positive, got {self.sensor_period}")
    if not 0 <= self.max_latency <= 1.0:
      raise ValueError(f"timing.max_latency must be in [0, 1] s, got {self.max_latency}")
    if self.horizon is not None and self.horizon <= 0:
      raise ValueError(f"timing.horizon must be positive, got {self.horizon}")
    if min(self.solver_iterations, self.ls_iterations, self.c_solver_iterations) < 1:
      raise ValueError("timing.solver_iterations, ls_iterations and c_solver_iterations must be >= 1")

  @property
  def control_dt(self) -> float:
    """Control period, s."""
    return self.dt * self.control_substeps

  @property
  def n_ticks(self) -> int:
    """Control ticks in one rollout."""
    if self.horizon is None:
      raise ValueError("timing.horizon is not resolved yet: build the scene first")
    return int(round(self.horizon / self.control_dt))

  @property
  def sensor_buffer(self) -> int:
    """Samples the sensors' delay buffer holds: enough for ``max_latency`` and one more."""
    return int(math.ceil(self.max_latency / max(self.sensor_period, self.control_dt) - 1e-9)) + 2


@dataclasses.dataclass(frozen=True)
class Task:
  """Where the grasp happens and where the object goes, in metres and seconds.

  Attributes:
    x_grasp: nominal object centre ahead of the palm origin at the grasp pose, m. The palm
      proximity sensor (x = 0.118 m) then sees a 65 mm cup at 6.5 cm: inside d_far, outside d_near.
    grasp_height: fingertip height above the table, as a fraction of the object's height.
    approach_distance: how far behind the grasp pose the wrist starts, along -x, m.
    approach_speed: wrist speed during the approach, m/s.
    lift_height: how high the object is lifted, m.
    place_offset: (x, y) of the place position from the grasp pose, m.
    lift_time, transport_time, hold_time: durations, s. The object must stay held at the place
      position for hold_time.
    place_tolerance: largest horizontal distance of the object's centre from the place position
      that still counts as placed, m.
    max_tilt: largest tilt of the object's axis from vertical at the place position, rad.
  """

  x_grasp: float = 0.215
  grasp_height: float = 0.55
  approach_distance: float = 0.20
  approach_speed: float = 0.4
  lift_height: float = 0.08
  place_offset: tuple[float, float] = (0.0, -0.15)
  lift_time: float = 0.4
  transport_time: float = 0.5
  hold_time: float = 0.3
  place_tolerance: float = 0.05
  max_tilt: float = 0.5236  # 30 deg

  def __post_init__(self):
    _finite("task", self)
    positive = ("x_grasp", "approach_distance", "approach_speed", "lift_height", "lift_time",
                "transport_time", "hold_time", "place_tolerance")
    for name in positive:
      if not getattr(self, name) > 0:
        raise ValueError(f"task.{name} must be positive, got {getattr(self, name)}")
    if not 0 < self.grasp_height < 1:
      raise ValueError(f"task.grasp_height is a fraction of the object's height, in (0, 1); "
                       f"got {self.grasp_height}")
    if len(self.place_offset) != 2:
      raise ValueError(f"task.place_offset must be (x, y) in m, got {self.place_offset}")
    if not 0 < self.max_tilt < math.pi / 2:
      raise ValueError(f"task.max_tilt must be in (0, pi/2) rad, got {self.max_tilt}")

  @property
  def approach_time(self) -> float:
    return self.approach_distance / self.approach_speed

  def horizon(self, t_fail: float) -> float:
    """The shortest horizon in which the slowest rollout can finish, s."""
    return (self.approach_time + t_fail + self.lift_time + self.transport_time + self.hold_time
            + HORIZON_MARGIN)


@dataclasses.dataclass(frozen=True)
class HandParams:
  """The platform's numbers that the paper does not publish (SI units).

  The defaults are the values of ``sim/assets/gripper.xml`` (a test keeps the two equal), which
  ``build_scene`` overwrites with these. Sources are in docs/modelling.md, "Where the numbers
  come from"; the sensitivity study varies them (docs/calibration.md, "The sensitivity study").

  Attributes:
    finger_kp, finger_kd: joint-law gains of the MCP, PIP and DIP joints, N m/rad, N m s/rad.
    tilt_kp, tilt_kd: the same for the fingers' base tilt joints.
    finger_torque: torque limit of every finger joint, N m.
    wrist_kp, wrist_kd: the Cartesian wrist's stiffness and damping per axis, N/m, N s/m.
    tip_friction, tip_torsional: fingertip sliding and torsional friction against the object
      (the torsional coefficient is a length, m).
    tip_condim: fingertip contact dimensionality (3 sliding, 4 with torsion, 6 with rolling).
    tip_solref, tip_solimp: fingertip contact softness (MuJoCo's solref and solimp).
    link_friction: sliding friction of the finger links and the palm against the object.
  """

  finger_kp: float = 1.5
  finger_kd: float = 0.01
  tilt_kp: float = 4.0
  tilt_kd: float = 0.02
  finger_torque: float = 1.5
  wrist_kp: float = 3000.0
  wrist_kd: float = 150.0
  tip_friction: float = 1.0
  tip_torsional: float = 0.02
  tip_condim: int = 4
  tip_solref: tuple[float, ...] = (0.02, 1.0)
  tip_solimp: tuple[float, ...] = (0.9, 0.95, 0.001, 0.5, 2.0)
  link_friction: float = 1.0

  def __post_init__(self):
    _finite("hand", self)
    for name in ("finger_kp", "finger_kd", "tilt_kp", "tilt_kd", "finger_torque", "wrist_kp",
                 "wrist_kd", "tip_friction", "link_friction"):
      if not getattr(self, name) > 0:
        raise ValueError(f"hand.{name} must be positive, got {getattr(self, name)}")
    if not 0 <= self.tip_torsional < 1:
      raise ValueError(f"hand.tip_torsional must be in [0, 1) m, got {self.tip_torsional}")
    if self.tip_condim not in (3, 4, 6):
      raise ValueError(f"hand.tip_condim must be 3, 4 or 6, got {self.tip_condim}")
    check_solref("hand.tip_solref", self.tip_solref)
    check_solimp("hand.tip_solimp", self.tip_solimp)


@dataclasses.dataclass(frozen=True)
class FingerGeometry:
  """Planar finger kinematics read back from the compiled model (gripper frame, metres).

  Attributes:
    base: (2, 3) tilt-joint positions of the left and right finger.
    mcp: (2, 3) MCP joint positions (the start of the planar chain).
    links: (3,) MCP-PIP, PIP-DIP, DIP-tip-centre lengths.
    tip_radius: fingertip sphere radius.
    side: (2,) +1 for the left finger (y > 0), -1 for the right.
  """

  base: np.ndarray
  mcp: np.ndarray
  links: np.ndarray
  tip_radius: float
  side: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
  """Everything static about one compiled scene. Built once per sweep by ``build_scene``."""

  model: mujoco.MjModel
  obj: ObjectSpec
  timing: Timing  # horizon resolved
  task: Task
  hand: HandParams
  fingers: FingerGeometry
  # indices into qpos / qvel
  wrist_qpos: np.ndarray
  finger_qpos: np.ndarray
  finger_qvel: np.ndarray
  wrist_qvel: np.ndarray
  object_qpos: int  # first of the free joint's 7 entries
  object_qvel: int
  # actuator order is ACTUATORS; Kp and Kd of the joint law, read from the bias terms
  kp: np.ndarray
  kd: np.ndarray
  # sites and geoms
  tip_sites: np.ndarray
  palm_site: int
  object_geom: int  # the object's true shape
  contact_geom: int  # the geom the gripper collides with: object_geom, or its proxy
  object_body: int  # its frame (origin at the centre of mass, z up) is the object's pose
  tip_geoms: np.ndarray
  contact_adr: np.ndarray  # sensordata address of each tip's contact sensor
  palm_origin: np.ndarray  # world position of the palm when the wrist slides read zero
  object_home: np.ndarray  # world position of the object's centre of mass at zero displacement
  proxy: str  # "capsule", "grip" or "none": what the gripper collides with (_object_body)
  # the other objects of a shelf scene (build_scene's neighbours), each (K,) in their order
  neighbours: tuple = ()
  neighbour_qpos: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))
  neighbour_body: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))
  neighbour_geom: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))
  neighbour_contact_geom: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))
  neighbour_home: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))

  @property
  def n_ticks(self) -> int:
    return self.timing.n_ticks

  @property
  def objects(self) -> tuple:
    """Every object of the scene, the grasped one first."""
    return (self.obj, *self.neighbours)

  @property
  def objects_qpos(self) -> np.ndarray:
    """(1 + K,) first qpos address of each object's free joint, the grasped one first."""
    return np.concatenate([[self.object_qpos], self.neighbour_qpos]).astype(int)

  @property
  def objects_geom(self) -> np.ndarray:
    """(1 + K,) each object's true geom (what a camera sees), the grasped one first."""
    return np.concatenate([[self.object_geom], self.neighbour_geom]).astype(int)


def proxy_half_length(obj: ObjectSpec, task: Task, tip_z=None) -> float | None:
  """Half-length of the straight side of the object's capsule proxy, m, or None where none fits.

  The capsule has the cylinder's radius and axis, and its straight side is the cylinder's whole
  side; its round caps reach past the cylinder's flat ends, into the table below (which it does
  not touch) and above the rim. It stands in for the cylinder wherever the band of heights in
  which gripper geoms touch the object, ``PROXY_BAND`` either side of the fingertips, lies on
  that side, so that no gripper geom comes near a cap. ``tip_z`` is the fingertips' height
  above the table, m, or a sequence of them, every one of which the side must hold (default:
  the task's grasp height on this object; an object on a shelf meets the fingertips at the
  grasp height of whichever object is the target).
  """
  if obj.shape != "cylinder" or not obj.proxy:
    return None
  half_height = obj.size[1] / 2
  tip_z = task.grasp_height * obj.size[1] if tip_z is None else tip_z
  tips = np.atleast_1d(np.asarray(tip_z, float)) - half_height  # fingertip heights, object frame
  return half_height if (np.abs(tips) + PROXY_BAND <= half_height).all() else None


def _object_body(spec: mujoco.MjSpec, obj: ObjectSpec, task: Task, hand: HandParams,
                 home: np.ndarray, name: str = "object", tip_z=None,
                 bumps: bool = False) -> str:
  """Add an object's body, ``name``, at ``home`` (its centre of mass); returns what the gripper
  collides with: "none" (the object's geom), "capsule" (a cylinder's capsule proxy) or "grip" (a
  copy of the geom that carries a soft object's own gripper-contact softness).

  ``bumps``: the scene holds other objects, which this one must collide with (collision bit 4).
  Objects meet each other through their true geoms, except a cylinder, which meets them
  through a capsule of its radius whose straight side is its side (MJX has no cylinder-box
  pair, and the capsule's pairs are closed-form); the true geoms then lose their contype, so
  that no two of them meet. Without ``bumps`` the model is what a one-object scene always was.
  """
  if obj.shape == "frustum":  # a convex mesh, its vertices in the body frame
    spec.add_mesh(name=f"{name}_mesh", uservert=obj.mesh_vertices())
    shape = dict(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"{name}_mesh")
  else:
    shape = dict(type={"cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
                       "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
                       "box": mujoco.mjtGeom.mjGEOM_BOX}[obj.shape], size=list(obj.mujoco_size))
  body = spec.worldbody.add_body(name=name, pos=home.tolist())
  body.add_freejoint(name=name)
  half = proxy_half_length(obj, task, tip_z)
  separate = half is not None or obj.soft_grip
  capsule = dict(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[obj.size[0] / 2, obj.height / 2, 0])
  # which collision bits the true geom and the gripper's proxy carry: 1 the table, 2 the
  # gripper, 4 the other objects (a cylinder's bumps go through a capsule)
  bump_true = 4 if bumps and obj.shape != "cylinder" else 0
  bump_proxy = 4 if bumps and half is not None else 0
  # contype 1 meets the table's conaffinity; conaffinity 1 the table's contype, 2 the gripper's
  table = dict(friction=[obj.friction, 0.005, 0.0001], condim=3, solref=list(obj.solref),
               solimp=list(obj.solimp), priority=1)
  body.add_geom(name=name, **shape, mass=obj.mass, **table,
                contype=bump_true if bumps else 1,
                conaffinity=(1 if separate else 3) | bump_true, material="object")
  if bumps and obj.shape == "cylinder" and half is None:  # the capsule for bumps alone
    body.add_geom(name=f"{name}_bump", **capsule, mass=0, **table, contype=4, conaffinity=4,
                  group=3)
  if not separate:
    return "none"
  if half is not None:
    shape = dict(capsule, size=[obj.size[0] / 2, half, 0])
  grip = table
  if obj.soft_grip:  # above the fingertips' priority: the object's softness, the tips' friction
    grip = dict(friction=[hand.tip_friction, hand.tip_torsional, 0.0001], condim=hand.tip_condim,
                solref=list(obj.grip_solref or hand.tip_solref),
                solimp=list(obj.grip_solimp or hand.tip_solimp), priority=3)
  body.add_geom(name=f"{name}_proxy", **shape, mass=0, **grip, contype=bump_proxy,
                conaffinity=2 | bump_proxy, group=3)
  return "capsule" if half is not None else "grip"


def _apply_hand(spec: mujoco.MjSpec, hand: HandParams) -> None:
  gains = {"wrist": (hand.wrist_kp, hand.wrist_kd, None), "tilt": (hand.tilt_kp, hand.tilt_kd,
                                                                     hand.finger_torque)}
  for act in spec.actuators:
    kind = "wrist" if act.name.startswith("wrist") else "tilt" if act.name.endswith("tilt") else ""
    kp, kd, limit = gains.get(kind, (hand.finger_kp, hand.finger_kd, hand.finger_torque))
    act.biasprm[1], act.biasprm[2] = -kp, -kd
    if limit is not None:
      act.forcerange = [-limit, limit]
  for name in TIP_GEOMS:
    g = spec.geom(name)
    g.friction = [hand.tip_friction, hand.tip_torsional, 0.0001]
    g.condim = hand.tip_condim
    g.solref = list(hand.tip_solref)
    g.solimp = list(hand.tip_solimp)
    g.priority = 2
  for name in LINK_GEOMS:
    g = spec.geom(name)
    g.friction = [hand.link_friction, 0.02, 0.0001]
    g.priority = 2


def build_scene(obj: ObjectSpec | str = "cup", timing: Timing | None = None,
                task: Task | None = None, hand: HandParams | None = None,
                t_fail: float = 3.0, neighbours=()) -> Scene:
  """Compile the scene for ``obj`` and resolve its static facts.

  Args:
    obj: an ``ObjectSpec`` or the name of a registered object.
    timing: physics and control rates (defaults: ``Timing()``).
    task: grasp and place layout (defaults: ``Task()``).
    hand: the platform's parameters (defaults: ``HandParams()``).
    t_fail: the controllers' grasp time limit, s, which a horizon of None makes room for.
    neighbours: other objects (``ObjectSpec`` or names) that share the table with ``obj``, a
      shelf's clutter: bodies ``nb0``, ``nb1``, ... that collide with the table, the gripper and
      every other object, are seen by the proximity sensors, the fingertip contact sensors and
      the camera, and wait at ``PARK_X`` until a rollout places them (``Batch.poses``).

  Returns:
    The ``Scene``.
  """
  if isinstance(obj, str):
    obj = get_object(obj)
  neighbours = tuple(get_object(o) if isinstance(o, str) else o for o in neighbours)
  timing = timing or Timing()
  task = task or Task()
  hand = hand or HandParams()
  if timing.horizon is None:
    timing = dataclasses.replace(timing, horizon=round(task.horizon(t_fail), 6))
  spec, layout = _scene_spec(obj, neighbours, timing, task, hand)
  model = spec.compile()
  return _resolve(model, obj, neighbours, timing, task, hand, layout)


class _Layout(NamedTuple):
  """Where ``_scene_spec`` put things, for ``_resolve``."""

  object_home: np.ndarray  # (3,) the object's centre of mass at the nominal location
  palm_origin: np.ndarray  # (3,) the wrist slides' origin
  proxy: str  # what the gripper collides with (_object_body)
  contact_name: str  # the geom the fingertip contact sensors watch
  parked: np.ndarray  # (N, 3) each neighbour's waiting position
  nb_contact: list  # each neighbour's geom the gripper touches


def _scene_spec(obj: ObjectSpec, neighbours: tuple, timing: Timing, task: Task,
                hand: HandParams) -> tuple[mujoco.MjSpec, _Layout]:
  """The scene's MJCF as a spec: the timing and the hand's parameters written in, the wrist
  placed for the grasp height, the object and its neighbours added with their contact sensors."""
  spec = mujoco.MjSpec.from_file(str(ASSETS / "scene.xml"))
  spec.option.timestep = timing.dt
  spec.option.iterations = timing.solver_iterations
  spec.option.ls_iterations = timing.ls_iterations
  spec.option.cone = CONES[timing.cone]
  spec.option.impratio = timing.impratio
  _apply_hand(spec, hand)

  object_home = np.array([0.0, 0.0, obj.com_height])
  grasp_z = task.grasp_height * obj.height
  # palm origin such that the fingertips (in the finger bases' plane) are at grasp_z
  finger_z = float(spec.body("l_base").pos[2])
  palm_origin = np.array([-task.x_grasp, 0.0, grasp_z - finger_z])
  spec.body("wrist").pos = palm_origin.tolist()
  bumps = bool(neighbours)
  # any object of a shelf scene may be the target (episode.Batch.target), so the fingertips
  # may meet every object at every object's grasp height
  tip_zs = tuple(task.grasp_height * o.height for o in (obj, *neighbours)) if bumps else None
  proxy = _object_body(spec, obj, task, hand, object_home, tip_z=tip_zs, bumps=bumps)
  contact_name = "object" if proxy == "none" else "object_proxy"
  for sensor in spec.sensors:  # the fingertip contact sensors watch what the tips touch
    sensor.refname = contact_name
  parked = np.array([[PARK_X - k, 0.0, o.com_height] for k, o in enumerate(neighbours)])
  nb_contact = []
  for k, o in enumerate(neighbours):
    name = f"nb{k}"
    p = _object_body(spec, o, task, hand, parked[k], name=name, tip_z=tip_zs, bumps=True)
    nb_contact.append(name if p == "none" else f"{name}_proxy")
    for tip in TIP_GEOMS:  # each fingertip feels the neighbour too
      ref = spec.sensor(f"{tip}_contact")
      spec.add_sensor(name=f"{tip}_{name}_contact", type=ref.type, objtype=ref.objtype,
                      objname=tip, reftype=ref.reftype, refname=nb_contact[-1],
                      intprm=list(ref.intprm))
  return spec, _Layout(object_home, palm_origin, proxy, contact_name, parked, nb_contact)


def _finger_geometry(model: mujoco.MjModel, bid, sid, gid) -> FingerGeometry:
  """The fingers' geometry in the palm (gripper) frame, read back from the compiled model
  (``bid``, ``sid``, ``gid``: a body's, site's and geom's id by name)."""
  # body_pos are relative to the parent body
  base = np.stack([model.body_pos[bid("l_base")], model.body_pos[bid("r_base")]])
  mcp = base + np.stack([model.body_pos[bid("l_prox")], model.body_pos[bid("r_prox")]])
  links_of = lambda f: np.array([model.body_pos[bid(f"{f}_mid")][0],
                                 model.body_pos[bid(f"{f}_dist")][0],
                                 model.site_pos[sid(f"{f}_tip")][0]])
  links = links_of("l")
  if not np.allclose(links, links_of("r")):
    raise RuntimeError("gripper.xml: the controllers assume mirror-image fingers, but the link "
                       f"lengths differ: left {links_of('l')}, right {links_of('r')}")
  # the baseline's open pose is computed from the left MCP for both fingers
  if not np.allclose(mcp[1], mcp[0] * np.array([1.0, -1.0, 1.0]), atol=1e-9):
    raise RuntimeError("gripper.xml: the controllers assume mirror-image fingers, but the MCP "
                       f"joints are not mirrored in y: left {mcp[0]}, right {mcp[1]}")
  tip_radius = float(model.geom_size[gid("l_tip")][0])
  return FingerGeometry(base=base, mcp=mcp, links=links, tip_radius=tip_radius,
                        side=np.array([1.0, -1.0]))


def _resolve(model: mujoco.MjModel, obj: ObjectSpec, neighbours: tuple, timing: Timing,
             task: Task, hand: HandParams, layout: _Layout) -> Scene:
  """The ``Scene`` of the compiled ``model``: every name the traced code needs as an index."""
  object_home, palm_origin, proxy, contact_name, parked, nb_contact = layout

  def jid(name):
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

  def sid(name):
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)

  def gid(name):
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

  def bid(name):
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)

  act_names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(model.nu)]
  if tuple(act_names) != ACTUATORS:
    raise RuntimeError(f"gripper.xml must declare actuators in the order {ACTUATORS}, got {act_names}")
  fingers = _finger_geometry(model, bid, sid, gid)

  obj_joint = jid("object")
  # the grasped object's two sensors, then each neighbour's (left tip, right tip)
  names = [f"{tip}_contact" for tip in TIP_GEOMS] + [
      f"{tip}_nb{k}_contact" for k in range(len(neighbours)) for tip in TIP_GEOMS]
  contact_adr = np.array([
      model.sensor_adr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, n)] for n in names])
  kp = -model.actuator_biasprm[:, 1].copy()
  kd = -model.actuator_biasprm[:, 2].copy()
  for a in (object_home, palm_origin, parked):  # static facts: a caller's edit must not leak
    a.flags.writeable = False

  return Scene(
      model=model, obj=obj, timing=timing, task=task, hand=hand, fingers=fingers,
      wrist_qpos=np.array([model.jnt_qposadr[jid(n)] for n in WRIST_JOINTS]),
      finger_qpos=np.array([model.jnt_qposadr[jid(n)] for n in FINGER_JOINTS]),
      wrist_qvel=np.array([model.jnt_dofadr[jid(n)] for n in WRIST_JOINTS]),
      finger_qvel=np.array([model.jnt_dofadr[jid(n)] for n in FINGER_JOINTS]),
      object_qpos=int(model.jnt_qposadr[obj_joint]),
      object_qvel=int(model.jnt_dofadr[obj_joint]),
      kp=kp, kd=kd,
      tip_sites=np.array([sid(n) for n in TIP_SITES]),
      palm_site=sid("tof_palm"),
      object_geom=gid("object"),
      contact_geom=gid(contact_name),
      object_body=bid("object"),
      tip_geoms=np.array([gid(n) for n in TIP_GEOMS]),
      contact_adr=contact_adr,
      palm_origin=palm_origin,
      object_home=object_home,
      proxy=proxy,
      neighbours=neighbours,
      neighbour_qpos=np.array([model.jnt_qposadr[jid(f"nb{k}")] for k in range(len(neighbours))],
                              int),
      neighbour_body=np.array([bid(f"nb{k}") for k in range(len(neighbours))], int),
      neighbour_geom=np.array([gid(f"nb{k}") for k in range(len(neighbours))], int),
      neighbour_contact_geom=np.array([gid(n) for n in nb_contact], int),
      neighbour_home=parked.reshape(-1, 3),
  )


def yaw_quat(yaw) -> np.ndarray:
  """Unit quaternion (w, x, y, z) of a rotation by ``yaw`` rad about the world z axis."""
  return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def initial_qpos(scene: Scene, dx: float, dy: float, yaw: float = 0.0) -> np.ndarray:
  """qpos at the start of a rollout with the object displaced by (dx, dy) m and turned by yaw rad.

  The wrist starts ``approach_distance`` behind the grasp pose; fingers start straight (the
  controllers' first command moves them to their open-hand pose during the approach).
  """
  q = scene.model.qpos0.copy()
  q[scene.wrist_qpos[0]] = -scene.task.approach_distance
  q[scene.object_qpos:scene.object_qpos + 3] = scene.object_home + np.array([dx, dy, 0.0])
  q[scene.object_qpos + 3:scene.object_qpos + 7] = yaw_quat(yaw)
  return q


def target_order(scene: Scene, target: int = 0) -> np.ndarray:
  """(1 + K,) the scene's objects (0 the scene's first, ``Scene.objects``) as a rollout whose
  target is object ``target`` lists them: the target first, then the others in scene order."""
  n = len(scene.objects)
  if not 0 <= target < n:
    raise ValueError(f"target {target} is not an object of a scene of {n}")
  return np.array([target] + [j for j in range(n) if j != target])


def target_raise(scene: Scene, target: int = 0) -> float:
  """How far above the scene's grasp height (its first object's) the hand grasps object
  ``target`` of a shelf scene, m: the task's grasp height on that object."""
  objects = scene.objects
  return scene.task.grasp_height * (objects[target].height - objects[0].height)


def pose_qpos(scene: Scene, poses, target: int = 0, raise_z: float = 0.0) -> np.ndarray:
  """qpos at the start of a rollout with every object's free-joint pose given: ``poses`` (1 + K,
  7) positions (m) and unit quaternions, object ``target`` first and the others in scene order
  (``target_order``), in the rollout's frame (the nominal grasp location at the origin); the
  hand raised by ``raise_z`` m."""
  q = initial_qpos(scene, 0.0, 0.0)
  q[scene.wrist_qpos[2]] += raise_z
  adrs = scene.objects_qpos[target_order(scene, target)]
  for adr, pose in zip(adrs, np.asarray(poses, float)):
    q[adr:adr + 7] = pose
  return q


def gripper_geoms(scene: Scene) -> set:
  """The gripper's geoms: every geom of a body that is neither the world nor an object."""
  m = scene.model
  objects = {int(scene.object_body), *scene.neighbour_body.tolist()}
  return {g for g in range(m.ngeom) if m.geom_bodyid[g] != 0 and m.geom_bodyid[g] not in objects}


def touching_gripper(scene: Scene, data: mujoco.MjData) -> bool:
  """Whether any gripper geom touches any object in ``data`` (after ``mj_forward``)."""
  m = scene.model
  gripper = gripper_geoms(scene)
  objects = {g for g in range(m.ngeom) if m.geom_bodyid[g] != 0} - gripper
  c = data.contact
  return any({int(a), int(b)} & gripper and {int(a), int(b)} & objects
             for a, b in zip(c.geom1[:data.ncon], c.geom2[:data.ncon]))


def starts_clear(scene: Scene, poses, targets=None, raise_z=None) -> np.ndarray:
  """For each rollout of a shelf scene, every object's start pose given (``poses`` (n, 1 + K,
  7), its target's first, as ``pose_qpos`` takes them; ``targets`` (n,) each rollout's target
  object, default 0; ``raise_z`` (n,) how far its hand starts above the scene's grasp height,
  m, default 0), whether the hand's start pose touches no object (C MuJoCo on the host, one
  ``mj_forward`` each): (n,) bool."""
  poses = np.asarray(poses, float)
  n = len(poses)
  targets = np.zeros(n, int) if targets is None else np.asarray(targets, int)
  raise_z = np.zeros(n) if raise_z is None else np.asarray(raise_z, float)
  data = mujoco.MjData(scene.model)
  clear = []
  for p, t, z in zip(poses, targets, raise_z):
    data.qpos[:] = pose_qpos(scene, p, int(t), float(z))
    mujoco.mj_forward(scene.model, data)
    clear.append(not touching_gripper(scene, data))
  return np.array(clear, bool)


def start_contacts(scene: Scene, dx, dy, yaw=None) -> np.ndarray:
  """For each displacement (m) and yaw (rad), arrays of one shape, whether the start pose already
  has the gripper touching the object (C MuJoCo collision on the host, one ``mj_forward`` each).

  A rollout whose object starts touching (or inside) the gripper is no grasp attempt: the
  contact solver would shove it out at the first step. The engines refuse such batches.
  """
  m = scene.model
  data = mujoco.MjData(m)
  yaw = np.zeros(np.shape(dx)) if yaw is None else yaw
  hits = []
  for x, y, a in zip(np.ravel(dx), np.ravel(dy), np.ravel(yaw)):
    data.qpos[:] = initial_qpos(scene, float(x), float(y), float(a))
    mujoco.mj_forward(m, data)
    hits.append(touching_gripper(scene, data))
  return np.array(hits, bool).reshape(np.shape(dx))
