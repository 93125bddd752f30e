"""The simulated platform: the MJCF scene with its object, and the static facts read back from it.

``build_scene`` runs once on the host. It loads ``assets/scene.xml`` (which includes
``assets/gripper.xml``), adds the object from its data entry, places the wrist, applies the timing,
compiles with C MuJoCo and resolves every name the traced code needs into an index. What it returns
(``Scene``) holds only static things; everything that changes during a rollout lives in the
engines' state.

World layout: the table top is the plane z = 0. The object's nominal position is the world origin
(on the table). The wrist's slide joints read zero when the palm is at the nominal grasp pose, with
the nominal object centre at ``Task.x_grasp`` ahead of the palm, so the wrist target of the
approach is simply 0.
"""

from __future__ import annotations

import dataclasses
import pathlib

import mujoco
import numpy as np

from mjx_reflex.objects import ObjectSpec, get_object

ASSETS = pathlib.Path(__file__).parent / "assets"

# Joint, actuator and site names in the order the code uses them. Fingers: left then right, each
# (tilt, mcp, pip, dip).
FINGER_JOINTS = ("l_tilt", "l_mcp", "l_pip", "l_dip", "r_tilt", "r_mcp", "r_pip", "r_dip")
WRIST_JOINTS = ("wrist_x", "wrist_y", "wrist_z")
ACTUATORS = WRIST_JOINTS + FINGER_JOINTS
TIP_SITES = ("l_tip", "r_tip")


@dataclasses.dataclass(frozen=True)
class Timing:
  """Rates of the simulation, all in seconds.

  Attributes:
    dt: physics timestep (1 kHz: the arm's joint loops on the real robot run at 1 kHz).
    control_substeps: physics steps per control tick; 3 gives 333 Hz, the paper's "roughly 300 Hz"
      command rate. Commands are held between ticks and the joint law runs every physics step.
    sensor_period: proximity and contact sampling period (200 Hz on the real sensors).
    horizon: rollout length; long enough for the approach, t_fail of grasping, lift, transport
      and the hold at the place position.
    solver_iterations, ls_iterations: Newton solver and line-search iteration caps (MJX).
    c_solver_iterations: the same caps for the C MuJoCo engine. With elliptic cones and 8
      iterations C MuJoCo's solver stops short on the pinch contacts (a fingertip sinks 8 mm into
      the cup and squeezes it out) where MJX's converges; at 50 the engines agree on the checked
      cells (BENCHMARKS.md, "Two engines"). C MuJoCo stops early once converged, so the cap costs
      little.
  """

  dt: float = 0.001
  control_substeps: int = 3
  sensor_period: float = 0.005
  horizon: float = 5.0
  solver_iterations: int = 8
  ls_iterations: int = 8
  c_solver_iterations: int = 50

  def __post_init__(self):
    if not (0 < self.dt <= 0.002):
      raise ValueError(f"timing.dt must be in (0, 0.002] s (physics at 500 Hz or faster), got {self.dt}")
    if self.control_substeps < 1:
      raise ValueError(f"timing.control_substeps must be >= 1, got {self.control_substeps}")
    if self.sensor_period < self.control_dt - 1e-12:
      raise ValueError(
          f"timing.sensor_period ({self.sensor_period} s) is shorter than a control tick "
          f"({self.control_dt} s); sensors are sampled at control ticks"
      )
    if self.horizon <= 0:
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
    return int(round(self.horizon / self.control_dt))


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

  @property
  def approach_time(self) -> float:
    return self.approach_distance / self.approach_speed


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
  timing: Timing
  task: Task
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
  object_geom: int
  object_body: int
  tip_geoms: np.ndarray
  contact_adr: np.ndarray  # sensordata address of each tip's contact sensor
  palm_origin: np.ndarray  # world position of the palm when the wrist slides read zero
  object_home: np.ndarray  # world position of the object's centre at zero displacement

  @property
  def n_ticks(self) -> int:
    return self.timing.n_ticks


def _object_body(spec: mujoco.MjSpec, obj: ObjectSpec, home: np.ndarray) -> None:
  shape = {"cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
           "box": mujoco.mjtGeom.mjGEOM_BOX}[obj.shape]
  body = spec.worldbody.add_body(name="object", pos=home.tolist())
  body.add_freejoint(name="object")
  body.add_geom(
      name="object", type=shape, size=list(obj.mujoco_size), mass=obj.mass,
      friction=[obj.friction, 0.005, 0.0001], condim=3,
      # conaffinity 3: the table (contype 1) and the gripper (contype 2) both touch it
      contype=1, conaffinity=3, material="object",
  )


def build_scene(obj: ObjectSpec | str = "cup", timing: Timing | None = None,
                task: Task | None = None) -> Scene:
  """Compile the scene for ``obj`` and resolve its static facts.

  Args:
    obj: an ``ObjectSpec`` or the name of a registered object.
    timing: physics and control rates (defaults: ``Timing()``).
    task: grasp and place layout (defaults: ``Task()``).

  Returns:
    The ``Scene``.
  """
  if isinstance(obj, str):
    obj = get_object(obj)
  timing = timing or Timing()
  task = task or Task()

  spec = mujoco.MjSpec.from_file(str(ASSETS / "scene.xml"))
  spec.option.timestep = timing.dt
  spec.option.iterations = timing.solver_iterations
  spec.option.ls_iterations = timing.ls_iterations

  object_home = np.array([0.0, 0.0, obj.height / 2])
  grasp_z = task.grasp_height * obj.height
  # palm origin such that the fingertips (in the finger bases' plane) are at grasp_z
  finger_z = float(spec.body("l_base").pos[2])
  palm_origin = np.array([-task.x_grasp, 0.0, grasp_z - finger_z])
  spec.body("wrist").pos = palm_origin.tolist()
  _object_body(spec, obj, object_home)
  model = spec.compile()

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

  # Finger geometry, in the palm (gripper) frame: body_pos are relative to the parent body.
  base = np.stack([model.body_pos[bid("l_base")], model.body_pos[bid("r_base")]])
  mcp = base + np.stack([model.body_pos[bid("l_prox")], model.body_pos[bid("r_prox")]])
  links_of = lambda f: np.array([model.body_pos[bid(f"{f}_mid")][0],
                                 model.body_pos[bid(f"{f}_dist")][0],
                                 model.site_pos[sid(f"{f}_tip")][0]])
  links = links_of("l")
  if not np.allclose(links, links_of("r")):
    raise RuntimeError("gripper.xml: the controllers assume mirror-image fingers, but the link "
                       f"lengths differ: left {links_of('l')}, right {links_of('r')}")
  tip_radius = float(model.geom_size[gid("l_tip")][0])
  fingers = FingerGeometry(base=base, mcp=mcp, links=links, tip_radius=tip_radius,
                           side=np.array([1.0, -1.0]))

  obj_joint = jid("object")
  contact_adr = np.array([
      model.sensor_adr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, n)]
      for n in ("l_tip_contact", "r_tip_contact")
  ])
  kp = -model.actuator_biasprm[:, 1].copy()
  kd = -model.actuator_biasprm[:, 2].copy()

  return Scene(
      model=model, obj=obj, timing=timing, task=task, fingers=fingers,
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
      object_body=bid("object"),
      tip_geoms=np.array([gid("l_tip"), gid("r_tip")]),
      contact_adr=contact_adr,
      palm_origin=palm_origin,
      object_home=object_home,
  )


def initial_qpos(scene: Scene, dx: float, dy: float) -> np.ndarray:
  """qpos at the start of a rollout with the object displaced by (dx, dy) metres.

  The wrist starts ``approach_distance`` behind the grasp pose; fingers start straight (the
  controllers' first command moves them to their open-hand pose during the approach).
  """
  q = scene.model.qpos0.copy()
  q[scene.wrist_qpos[0]] = -scene.task.approach_distance
  q[scene.object_qpos:scene.object_qpos + 3] = scene.object_home + np.array([dx, dy, 0.0])
  q[scene.object_qpos + 3:scene.object_qpos + 7] = (1.0, 0.0, 0.0, 0.0)
  return q


def start_contacts(scene: Scene, dx, dy) -> np.ndarray:
  """For each displacement (m, arrays of one shape), whether the start pose already has the
  gripper touching the object (C MuJoCo collision on the host, one ``mj_forward`` per pair).

  A rollout whose object starts touching (or inside) the gripper is no grasp attempt: the
  contact solver would shove it out at the first step. ``MJXEngine.run`` refuses such batches.
  """
  m = scene.model
  data = mujoco.MjData(m)
  gripper = set(range(m.ngeom)) - {scene.object_geom} - {
      g for g in range(m.ngeom) if m.geom_bodyid[g] == 0}
  hits = []
  for x, y in zip(np.ravel(dx), np.ravel(dy)):
    data.qpos[:] = initial_qpos(scene, float(x), float(y))
    mujoco.mj_forward(m, data)
    c = data.contact
    hits.append(any(
        {int(a), int(b)} & gripper and scene.object_geom in (int(a), int(b))
        for a, b in zip(c.geom1[:data.ncon], c.geom2[:data.ncon])))
  return np.array(hits, bool).reshape(np.shape(dx))
