"""What engine = "auto" means (engines/choice.py): the C engine without a GPU, and on a GPU the
engine that ran this host's sweeps faster, its prior rate standing in until it has run one."""

import json

import pytest

from mjx_reflex.engines import choice
from mjx_reflex.experiments import config
from mjx_reflex.experiments.grid import sweep
from fakes import install
from test_sweep import TOML  # the sweep tests' small sweep

H = "NVIDIA H100 80GB HBM3 | 16 cores"


def test_without_a_gpu_auto_is_the_c_engine_whatever_was_measured():
  assert choice.decide(False, "cpu | 2 cores", 2, {"cpu | 2 cores": {"mjx": 1e6}}) == (
      "c", "no GPU")


@pytest.mark.parametrize("cores, want", [(16, "c"), (4, "mjx")])
def test_before_any_measurement_the_priors_decide_by_the_hosts_cores(cores, want):
  """The C engine's prior is per core (11.2 rollouts/s), MJX's a whole GPU's (166.3): a 16-core
  host's cores outrun the GPU's prior, four cores do not."""
  engine, why = choice.decide(True, H, cores, {})
  assert engine == want
  assert f"c {11.2 * cores:.1f} rollouts/s (prior)" in why and "mjx 166.3 rollouts/s (prior)" in why


def test_a_measured_rate_on_this_host_replaces_the_prior():
  rates = {H: {"mjx": 400.0}, "NVIDIA H200 | 16 cores": {"mjx": 1.0}}
  engine, why = choice.decide(True, H, 16, rates)
  assert engine == "mjx" and "mjx 400.0 rollouts/s (measured)" in why
  rates[H]["c"] = 410.0  # once both are measured, the faster wins, by the numbers alone
  assert choice.decide(True, H, 16, rates)[0] == "c"
  # another host's numbers are not this one's: an H200 host's slow MJX says nothing here
  assert choice.decide(True, "NVIDIA H200 | 16 cores", 4, rates)[0] == "c"


def test_record_keeps_the_last_rate_of_each_engine_per_host(tmp_path):
  path = tmp_path / "rates.json"
  assert choice.record("mjx", 999, 10.0, H, path) is None and not path.exists()  # too short
  assert choice.record("mjx", 7344, 0.0, H, path) is None
  assert choice.record("mjx", 7344, 20.0, H, path) == pytest.approx(367.2)
  assert choice.record("c", 7344, 40.0, H, path) == pytest.approx(183.6)
  assert choice.record("mjx", 7344, 30.0, H, path) == pytest.approx(244.8)
  assert choice.record("c", 2000, 10.0, "other | 2 cores", path) == 200.0
  assert json.loads(path.read_text()) == {H: {"c": 183.6, "mjx": 244.8},
                                          "other | 2 cores": {"c": 200.0}}
  assert choice.read_rates(path) == json.loads(path.read_text())
  path.write_text("{not json")
  assert choice.read_rates(path) == {}
  path.write_text("[1, 2]")
  assert choice.read_rates(path) == {}


def test_the_host_is_its_gpus_kind_and_its_cores():
  class Dev:
    def __init__(self, platform, kind):
      self.platform, self.device_kind = platform, kind
  assert choice.host_key([Dev("cpu", "cpu"), Dev("gpu", "NVIDIA H200")], 16) == (
      "NVIDIA H200 | 16 cores")
  assert choice.host_key([Dev("cpu", "cpu")], 2) == "cpu | 2 cores"


def test_pick_engine_auto_on_this_cpu_and_explicit_names(monkeypatch):
  assert config.pick_engine("auto") == "c"  # CI's machines have no GPU
  assert config.pick_engine("mjx") == "mjx" and config.pick_engine("c") == "c"
  monkeypatch.setattr(choice, "auto", lambda: ("mjx", "pretend"))
  assert config.pick_engine("auto") == "mjx"
  with pytest.raises(config.ConfigError, match="unknown engine 'gpu'"):
    config.pick_engine("gpu")




def test_a_finished_sweep_records_its_rate_and_a_resumed_one_does_not(tmp_path, monkeypatch):
  fake = install(monkeypatch)
  path = tmp_path / "rates.json"
  monkeypatch.setenv("MJX_REFLEX_RATES", str(path))
  monkeypatch.setattr(choice, "MIN_ROLLOUTS", 10)
  monkeypatch.setattr(choice, "host_key", lambda *a, **k: "this host")
  cfg = config.parse_config(TOML)
  fake.fail_after = 3
  with pytest.raises(KeyboardInterrupt):
    sweep.run_sweep(cfg, tmp_path / "a", engine="mjx", quiet=True, figures=False)
  fake.fail_after = None
  sweep.run_sweep(cfg, tmp_path / "a", engine="mjx", quiet=True, figures=False)
  assert not path.exists()  # stopped, then resumed: neither run is a whole sweep's rate
  summary = sweep.run_sweep(cfg, tmp_path / "b", engine="mjx", quiet=True, figures=False)
  rate = json.loads(path.read_text())["this host"]["mjx"]
  assert rate == pytest.approx(cfg.n_rollouts / summary["provenance"]["wall_s"], rel=0.05)


def test_mujoco_warp_is_a_candidate_only_where_warp_is_installed_and_rated():
  rates = {H: {"mjx-warp": 900.0, "c": 180.0}}
  assert choice.decide(True, H, 16, rates, warp=True)[0] == "mjx-warp"
  engine, why = choice.decide(True, H, 16, rates, warp=False)  # no warp-lang: never picked
  assert engine == "c" and "mjx-warp" not in why
  rates[H]["c"] = 950.0
  assert choice.decide(True, H, 16, rates, warp=True)[0] == "c"
  # without a rate of its own on this host, Warp's prior stands in (none: not a candidate)
  exp = choice.expected_rates(H, 16, {}, warp=True)
  assert ("mjx-warp" in exp) == (choice.PRIOR_MJX_WARP is not None)
  # its prior, a warm sweep, outruns a fresh 16-core host's C engine and MJX
  assert choice.decide(True, H, 16, {}, warp=True)[0] == "mjx-warp"
