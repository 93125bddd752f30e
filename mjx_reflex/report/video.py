"""Videos of one rollout (``mjx-reflex show --video out.gif``): MuJoCo's renderer, or matplotlib.

MuJoCo's renderer needs an OpenGL back end, which MuJoCo picks when it is first imported: EGL
(a GPU host's driver, or Mesa's software EGL on a CPU host: Debian's ``libegl1`` and
``libegl-mesa0``) or OSMesa (Debian's ``libosmesa6``). So ``write`` renders in a child process
started with ``MUJOCO_GL`` set, trying EGL and then OSMesa (or only the one the user set), and
where neither works it draws a top and side view with matplotlib instead. The child gets the
scene as data: its compiled model as an MJB file (``mujoco.mj_saveModel``) beside the frames,
so any scene renders, a sweep file's or a shelf's. Either way each
fingertip's contact force is drawn as an arrow, 1 cm per newton, whose head is at the contact
point (so that it lies outside the tip and the object), and a phase label tells what the
controller is doing. GIFs need nothing more (Pillow comes with matplotlib); MP4s need ``ffmpeg``
on the PATH (Debian's ``ffmpeg``).
"""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys
import tempfile

import numpy as np

FPS = 30
SIZE = (480, 640)  # height, width
ARROW_M_PER_N = 0.01
BACKENDS = ("egl", "osmesa")


def check_format(path: pathlib.Path) -> None:
  if path.suffix not in (".gif", ".mp4"):
    raise ValueError(f"--video {path}: write a .gif or an .mp4")
  if path.suffix == ".mp4" and shutil.which("ffmpeg") is None:
    raise ValueError(f"--video {path}: an MP4 needs ffmpeg on the PATH (Debian: apt-get "
                     "install ffmpeg); a .gif needs nothing more")


def _frames_for_video(frames, fps: int = FPS):
  """The logged frames nearest to each video frame of a real-time video at ``fps``."""
  t = np.asarray(frames.t, float)
  want = np.arange(t[0], t[-1] + 1e-9, 1.0 / fps)
  return np.unique(np.searchsorted(t, want).clip(0, len(t) - 1))


def write(frames, scene, path, title: str = "", still: float | None = None) -> tuple[str, str]:
  """Render the rollout ``frames`` (one rollout's ``episode.LogFrame``) of ``scene`` to ``path``.

  ``still``: also write the frame nearest this time, s, as a PNG beside the video. Returns (the
  path written, the renderer: "mujoco-egl", "mujoco-osmesa" or "matplotlib").
  """
  import mujoco
  from mjx_reflex.control import controllers as ctl
  path = pathlib.Path(path)
  check_format(path)
  pick = _frames_for_video(frames)
  data = {"qpos": np.asarray(frames.qpos)[pick], "t": np.asarray(frames.t)[pick],
          "phase": np.asarray(frames.phase)[pick],
          "contact_pos": np.asarray(frames.contact_pos)[pick],
          "contact_force": np.asarray(frames.contact_force)[pick]}
  phases = np.array(ctl.PHASE_NAMES)
  tried = [os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else list(BACKENDS)
  with tempfile.TemporaryDirectory() as tmp:
    npz, mjb = pathlib.Path(tmp) / "frames.npz", pathlib.Path(tmp) / "scene.mjb"
    np.savez(npz, phases=phases, title=title, object_home=np.asarray(scene.object_home), **data)
    mujoco.mj_saveModel(scene.model, str(mjb))
    for backend in tried:
      env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
      args = [str(mjb), str(npz), str(path)] + ([str(still)] if still is not None else [])
      proc = subprocess.run([sys.executable, "-m", "mjx_reflex.report.video", *args], env=env,
                            capture_output=True, text=True)
      if proc.returncode == 0:
        return str(path), f"mujoco-{backend}"
  animate(data, scene, path, title, phases)
  if still is not None:
    i = int(np.argmin(np.abs(data["t"] - still)))
    animate({k: v[[i]] for k, v in data.items()}, scene, path.with_suffix(".still.gif"), title,
            phases)
    from PIL import Image
    Image.open(path.with_suffix(".still.gif")).convert("RGB").save(path.with_suffix(".png"))
    path.with_suffix(".still.gif").unlink()
  return str(path), "matplotlib"


def _arrow(scene_v, head, force):
  """Append an arrow for ``force`` (N) that ends at ``head`` to a MuJoCo ``MjvScene``."""
  import mujoco
  if scene_v.ngeom >= scene_v.maxgeom or np.linalg.norm(force) < 1e-3:
    return
  g = scene_v.geoms[scene_v.ngeom]
  mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.zeros(9),
                      np.array([0.9, 0.1, 0.1, 1.0], np.float32))
  mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, 0.006,
                       head - ARROW_M_PER_N * np.asarray(force), head)
  scene_v.ngeom += 1


def render(model_path: str, npz: str, out: str, still: str | None = None) -> None:
  """The child process: MuJoCo renders every frame of the scene whose compiled model is the MJB
  file ``model_path``, Pillow or ffmpeg writes the video (and the frame nearest ``still`` s as a
  PNG)."""
  import mujoco
  data = np.load(npz)
  m = mujoco.MjModel.from_binary_path(model_path)
  d = mujoco.MjData(m)
  h, w = SIZE
  m.vis.global_.offheight, m.vis.global_.offwidth = max(m.vis.global_.offheight, h), max(
      m.vis.global_.offwidth, w)
  m.vis.headlight.ambient[:] = 0.45
  m.vis.headlight.diffuse[:] = 0.55
  renderer = mujoco.Renderer(m, h, w)
  cam = mujoco.MjvCamera()
  cam.lookat[:] = data["object_home"] + np.array([-0.02, -0.05, 0.02])
  cam.distance, cam.azimuth, cam.elevation = 0.5, 205.0, -40.0
  images = []
  for i in range(len(data["t"])):
    d.qpos[:] = data["qpos"][i]
    mujoco.mj_kinematics(m, d)
    renderer.update_scene(d, camera=cam)
    for k in range(2):
      _arrow(renderer.scene, data["contact_pos"][i, k], data["contact_force"][i, k])
    images.append(_label(renderer.render(),
                         f"{float(data['t'][i]):.2f} s  {data['phases'][int(data['phase'][i])]}",
                         str(data["title"])))
  _save(images, pathlib.Path(out))
  if still is not None:
    from PIL import Image
    i = int(np.argmin(np.abs(data["t"] - float(still))))
    Image.fromarray(images[i]).save(pathlib.Path(out).with_suffix(".png"))


def _label(img: np.ndarray, text: str, title: str) -> np.ndarray:
  from PIL import Image, ImageDraw
  im = Image.fromarray(img)
  draw = ImageDraw.Draw(im)
  draw.rectangle([0, 0, im.width, 34], fill=(255, 255, 255))
  draw.text((6, 3), title[:100], fill=(0, 0, 0))
  draw.text((6, 18), text, fill=(150, 20, 20))
  return np.asarray(im)


def _save(images, out: pathlib.Path) -> None:
  from PIL import Image
  if out.suffix == ".gif":
    frames = [Image.fromarray(i).convert("P", palette=Image.Palette.ADAPTIVE) for i in images]
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=int(1000 / FPS),
                   loop=0)
    return
  h, w, _ = images[0].shape
  proc = subprocess.Popen(["ffmpeg", "-y", "-loglevel", "error", "-f", "rawvideo",
                           "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r", str(FPS), "-i", "-",
                           "-pix_fmt", "yuv420p", str(out)], stdin=subprocess.PIPE)
  for img in images:
    proc.stdin.write(np.ascontiguousarray(img).tobytes())
  proc.stdin.close()
  if proc.wait() != 0:
    raise RuntimeError(f"ffmpeg could not write {out}")


def _geom_outlines(scene, d):
  """Each collision geom as drawable data: ('seg', p0, p1, r) or ('circle', c, r), world frame."""
  import mujoco
  m = scene.model
  out = []
  kind = {int(mujoco.mjtGeom.mjGEOM_SPHERE): "circle", int(mujoco.mjtGeom.mjGEOM_CAPSULE): "seg",
          int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cyl", int(mujoco.mjtGeom.mjGEOM_BOX): "box",
          int(mujoco.mjtGeom.mjGEOM_MESH): "mesh"}
  for g in range(m.ngeom):
    if (m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0) or m.geom_group[g] == 3:
      continue  # visual geoms and the object's collision proxy
    what = kind.get(int(m.geom_type[g]))
    pos, mat = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)
    size = m.geom_size[g]
    if what == "circle":
      out.append(("circle", pos, size[0]))
    elif what == "seg":
      axis = mat[:, 2] * size[1]
      out.append(("seg", pos - axis, pos + axis, size[0]))
    elif what in ("box", "cyl"):
      out.append((what, pos, mat, size))
    elif what == "mesh":  # its vertices (a convex mesh: the hull of their projection is exact)
      adr, n = m.mesh_vertadr[m.geom_dataid[g]], m.mesh_vertnum[m.geom_dataid[g]]
      out.append(("mesh", pos, mat, m.mesh_vert[adr:adr + n]))
  return out


def _hull(pts: np.ndarray) -> list[int]:
  """Indices of the 2-D convex hull of ``pts``, counter-clockwise (monotone chain)."""
  order = sorted(range(len(pts)), key=lambda i: (pts[i][0], pts[i][1]))
  cross = lambda o, a, b: ((pts[a][0] - pts[o][0]) * (pts[b][1] - pts[o][1])
                           - (pts[a][1] - pts[o][1]) * (pts[b][0] - pts[o][0]))
  hull = []
  for seq in (order, order[::-1]):
    part = []
    for i in seq:
      while len(part) >= 2 and cross(part[-2], part[-1], i) <= 0:
        part.pop()
      part.append(i)
    hull += part[:-1]
  return hull


def animate(data: dict, scene, out: pathlib.Path, title: str, phases) -> None:
  """The matplotlib fallback: the rollout from above and from the side, geoms as outlines."""
  import mujoco
  from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter
  from matplotlib.backends.backend_agg import FigureCanvasAgg
  from matplotlib.collections import LineCollection
  from matplotlib.figure import Figure
  from matplotlib.patches import Circle, Polygon
  m = scene.model
  d = mujoco.MjData(m)
  fig = Figure(figsize=(9.6, 5.0), layout="constrained")
  FigureCanvasAgg(fig)
  top, side = fig.subplots(1, 2)
  views = ((top, (1, 0), "from above: y (toward the left finger) [m]", "x (forward) [m]"),
           (side, (0, 2), "from the side: x (forward) [m]", "z (up) [m]"))
  home = scene.object_home

  def draw(i):
    d.qpos[:] = data["qpos"][i]
    mujoco.mj_kinematics(m, d)
    shapes = _geom_outlines(scene, d)
    for ax, (a, b), xl, yl in views:
      ax.clear()
      for s in shapes:
        if s[0] == "circle":
          ax.add_patch(Circle((s[1][a], s[1][b]), s[2], color="#3b6ea5", alpha=0.7))
        elif s[0] == "seg":
          ax.add_collection(LineCollection([[(s[1][a], s[1][b]), (s[2][a], s[2][b])]],
                                           linewidths=max(1.0, 2 * s[3] * 400), colors="#999999",
                                           alpha=0.8, capstyle="round"))
        else:  # boxes, cylinders as their 12-sided prism, meshes: the hull of the corners
          pos, mat, size = s[1:]
          if s[0] == "mesh":
            local = size
          elif s[0] == "box":
            local = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * size
          else:
            ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
            ring = np.stack([size[0] * np.cos(ang), size[0] * np.sin(ang)], 1)
            local = np.concatenate([np.c_[ring, np.full(12, z)] for z in (-size[1], size[1])])
          pts = (pos + local @ mat.T)[:, [a, b]]
          ax.add_patch(Polygon(pts[_hull(pts)], closed=True, color="#c0392b", alpha=0.6))
      for k in range(2):
        p, f = data["contact_pos"][i, k], ARROW_M_PER_N * data["contact_force"][i, k]
        if np.linalg.norm(f) > 1e-5:
          ax.annotate("", (p[a], p[b]), (p[a] - f[a], p[b] - f[b]),
                      arrowprops=dict(arrowstyle="->", color="#c0392b", lw=1.5))
      if b == 2:
        ax.axhline(0.0, color="#8b6d4c", lw=2)
      ax.set_xlim(home[a] - (0.25 if a == 0 else 0.2), home[a] + (0.15 if a == 0 else 0.2))
      ax.set_ylim(home[b] - (0.2 if b != 2 else 0.02), home[b] + (0.15 if b != 2 else 0.2))
      if a == 1:
        ax.invert_xaxis()  # +y (the left finger) on the left, as seen from behind the hand
      ax.set_aspect("equal")
      ax.set_xlabel(xl)
      ax.set_ylabel(yl)
      ax.grid(color="#eeeeee")
    fig.suptitle(f"{title}\n{float(data['t'][i]):.2f} s: {phases[int(data['phase'][i])]}",
                 fontsize=10)

  anim = FuncAnimation(fig, draw, frames=len(data["t"]), interval=1000 / FPS)
  writer = PillowWriter(fps=FPS) if out.suffix == ".gif" else FFMpegWriter(fps=FPS)
  anim.save(str(out), writer=writer, dpi=80)


if __name__ == "__main__":
  render(*sys.argv[1:5])
