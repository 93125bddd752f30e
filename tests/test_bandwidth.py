"""The bandwidth study's plumbing and findings, on a fake engine whose reflexes need bandwidth."""

import json

import numpy as np
import pytest

from mjx_reflex import cli
from mjx_reflex.experiments.grid import bandwidth
from fakes import FakeEngine, install


class SlowReflexEngine(FakeEngine):
  """The reflex controllers' success radius shrinks as the control tick, the sensor period or
  the latency grows; the baseline's never changes (it senses nothing)."""

  def run(self, batch, cparams=None, sparams=None):
    out, frames = super().run(batch, cparams, sparams)
    t = self.scene.timing
    lag = t.control_dt / 0.003 + t.sensor_period / 0.005 + (sparams.latency / 0.01 if sparams
                                                             else 0.0)
    r = np.hypot(batch.dx, batch.dy)
    reach = np.where(batch.variant == 0, 0.03, 0.03 + 0.05 / lag)
    return out._replace(success=r < reach), frames


@pytest.fixture
def fake(monkeypatch):
  return install(monkeypatch, SlowReflexEngine)


def test_the_bandwidth_study_runs_every_axis_and_finds_the_half_gain_points(tmp_path, fake):
  assert cli.main(["bandwidth", "--out", str(tmp_path), "--engine", "c", "--quiet",
                   "--figures", str(tmp_path / "figs")]) == 0
  found = json.loads((tmp_path / "findings.json").read_text())
  assert set(found) == {"control_rate", "sensor_rate", "latency", "noise", "speed_rate"}
  rate = found["control_rate"]
  assert rate["paper_value"] == pytest.approx(1000 / 3)
  assert rate["baseline"]["largest_move"] == 0  # the control of the study stays flat
  for c in ("partial", "full"):
    f = rate["controllers"][c]
    assert f["gain_at_paper"] > 0
    # the fake's gain halves where the control tick has doubled its lag term: between 333 Hz
    # and the rates below it
    assert 10 < f["half_gain_at"] < 333
  # latency halves the gain somewhere in its range; noise does nothing to this fake
  assert found["latency"]["controllers"]["full"]["half_gain_at"] is not None
  assert found["noise"]["controllers"]["full"]["half_gain_at"] is None
  assert "r2_distance_per_tick" in found["speed_rate"]
  for name in ("control_rate", "sensor_rate", "latency", "noise", "speed_rate"):
    assert (tmp_path / "figs" / f"bandwidth_{name}.png").stat().st_size > 10_000


def test_half_gain_crossing_interpolates_on_a_log_scale():
  x = np.array([300.0, 100.0, 30.0])
  g = np.array([10.0, 10.0, 0.0])
  at = bandwidth._crossing(x, g, 5.0, log=True)
  assert at == pytest.approx(np.sqrt(100 * 30))
  assert bandwidth._crossing(x, np.array([10.0, 9.0, 8.0]), 5.0, log=True) is None
