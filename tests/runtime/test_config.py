"""Run config loading: the shipped examples load; every error names file, key path, reason."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.errors import ConfigError
from companion.runtime.config import load_run_config, run_config_from_dict

ROOT = Path(__file__).resolve().parents[2]
FIELD = sorted((ROOT / "configs" / "field").glob("*.toml"))


def _base(tmp_path: Path) -> dict:
    scenario = tmp_path / "s.toml"
    scenario.write_text("# placeholder scenario path for config tests\n")
    return {
        "mission": {"scenario": "s.toml"},
        "vehicle": [{"id": "uav1", "url": "udpin://127.0.0.1:14540", "sysid": 1}],
    }


@pytest.mark.parametrize("path", FIELD, ids=[p.name for p in FIELD])
def test_shipped_field_configs_load(path: Path) -> None:
    cfg = load_run_config(path)
    assert cfg.scenario_path.is_file()
    assert len({v.sysid for v in cfg.vehicles}) == len(cfg.vehicles)
    assert cfg.setpoint_rate_hz >= 10


def test_defaults(tmp_path: Path) -> None:
    cfg = run_config_from_dict(_base(tmp_path), base_dir=tmp_path)
    assert cfg.bus.kind == "memory"
    assert cfg.companion_sysid == 245 and cfg.companion_compid == 191
    assert cfg.vehicles[0].autopilot == "px4"
    assert cfg.vehicle("uav1").sysid == 1
    assert cfg.cpu_latency_us is None  # no PM QoS request unless asked for
    assert cfg.plan_in_worker is False  # planned in the loop unless asked for


@pytest.mark.parametrize("value", [True, False])
def test_the_planner_worker_setting_is_read(tmp_path: Path, value: bool) -> None:
    data = _base(tmp_path) | {"companion": {"plan_in_worker": value}}
    assert run_config_from_dict(data, base_dir=tmp_path).plan_in_worker is value


def test_cpu_latency_request(tmp_path: Path) -> None:
    data = _base(tmp_path) | {"companion": {"cpu_latency_us": 0}}
    assert run_config_from_dict(data, base_dir=tmp_path).cpu_latency_us == 0


def test_the_vehicle_response_defaults_to_the_emulators_and_is_read(tmp_path: Path) -> None:
    """[response] (the escape guard's vehicle model) defaults to the bundled fixed wing's
    lags and limit, and a field config's values arrive as given."""
    from sim_vehicle.dynamics import DynamicsParams

    emu = DynamicsParams()
    cfg = run_config_from_dict(_base(tmp_path), base_dir=tmp_path)
    assert (cfg.response.accel_max_mps2, cfg.response.tau_v_s, cfg.response.tau_psi_s,
            cfg.response.tau_gamma_s) == (emu.accel_max_mps2, emu.tau_v_s, emu.tau_psi_s,
                                          emu.tau_gamma_s)
    from companion.planner.escape_lagged import VehicleResponse
    assert cfg.response.latency_s == VehicleResponse().latency_s     # one default
    data = _base(tmp_path) | {"response": {"accel_max_mps2": 3, "tau_psi_s": 0.8}}
    cfg = run_config_from_dict(data, base_dir=tmp_path)
    assert cfg.response.accel_max_mps2 == 3.0 and cfg.response.tau_psi_s == 0.8
    assert cfg.response.tau_v_s == emu.tau_v_s


def test_mqtt_host_port(tmp_path: Path) -> None:
    data = _base(tmp_path) | {"bus": {"url": "mqtt://127.0.0.1:18830"}}
    cfg = run_config_from_dict(data, base_dir=tmp_path)
    assert cfg.bus.host_port == ("127.0.0.1", 18830)


@pytest.mark.parametrize(
    ("edit", "path", "reason"),
    [
        (lambda d: d["vehicle"][0].update(sysid=300), "vehicle[0].sysid", "1..255"),
        (lambda d: d["vehicle"][0].update(url="http://x"), "vehicle[0].url", "udpin://"),
        (lambda d: d["vehicle"][0].update(autopilot="inav"), "vehicle[0].autopilot", "px4"),
        (lambda d: d["vehicle"][0].update(colour="red"), "vehicle[0].colour", "unknown key"),
        (lambda d: d["vehicle"].append(dict(d["vehicle"][0])), "vehicle[1].id", "duplicate"),
        (lambda d: d["vehicle"][0].update(sysid=245), "vehicle[0].sysid", "companion"),
        (lambda d: d["mission"].update(scenario="nope.toml"), "mission.scenario", "not exist"),
        (lambda d: d["mission"].update(speed_factor=-1), "mission.speed_factor", "> 0"),
        (lambda d: d.update(bus={"url": "amqp://h"}), "bus.url", "mqtt://"),
        (lambda d: d.update(companion={"setpoint_rate_hz": 2}), "companion.setpoint_rate_hz",
         "10 Hz"),
        (lambda d: d.update(companion={"cpu_latency_us": -1}), "companion.cpu_latency_us",
         "0..2000000000"),
        (lambda d: d.update(companion={"cpu_latency_us": 0.5}), "companion.cpu_latency_us",
         "integer"),
        (lambda d: d.update(companion={"plan_in_worker": "auto"}), "companion.plan_in_worker",
         "bool"),
        (lambda d: d.update(failsafe={"link_timeout_s": "3"}), "failsafe.link_timeout_s",
         "number"),
        (lambda d: d.pop("vehicle"), "vehicle", "missing"),
        (lambda d: d.update(response={"tau_psi_s": 0}), "response.tau_psi_s", "> 0"),
        (lambda d: d.update(response={"tau_roll_s": 1.0}), "response.tau_roll_s",
         "unknown key"),
        (lambda d: d.update(response={"latency_s": -0.1}), "response.latency_s", "≥ 0"),
    ],
)
def test_errors_name_path_and_reason(tmp_path: Path, edit, path: str, reason: str) -> None:
    data = _base(tmp_path)
    edit(data)
    with pytest.raises(ConfigError) as info:
        run_config_from_dict(data, source="field.toml", base_dir=tmp_path)
    assert info.value.file == "field.toml"
    assert info.value.path == path
    assert reason in info.value.reason


def test_password_file_read_at_connect(tmp_path: Path) -> None:
    data = _base(tmp_path) | {"bus": {"url": "mqtt://127.0.0.1:1883", "password_file": "pw"}}
    cfg = run_config_from_dict(data, base_dir=tmp_path)
    with pytest.raises(ConfigError, match="password"):
        cfg.bus.resolve_password()
    (tmp_path / "pw").write_text("s3cret\n")
    assert cfg.bus.resolve_password() == "s3cret"


def test_bad_toml(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[mission\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_run_config(bad)


def test_a_plan_rate_the_guards_vehicle_model_cannot_use_is_refused(tmp_path: Path) -> None:
    """With avoidance.escape_guard, a plan tick so long that a turn command is spent before
    the vehicle turns (tick ≥ ΔT − τ_ψ/20) stops the run before take-off, naming
    companion.plan_rate_hz; the default rate gives the guard the configured response."""
    import dataclasses

    from companion.runtime.team import TeamRuntime
    from companion.scenario import load_scenario

    sc = load_scenario(ROOT / "configs" / "scenarios" / "paper-6.3.toml")
    sc = dataclasses.replace(sc, avoidance=dataclasses.replace(sc.avoidance,
                                                               escape_guard=True))
    ids = [{"id": u.id, "url": f"udpin://127.0.0.1:{14600 + k}", "sysid": k + 1}
           for k, u in enumerate(sc.uavs)]
    data = _base(tmp_path) | {"vehicle": ids, "response": {"latency_s": 0.1}}
    cfg = run_config_from_dict(data, base_dir=tmp_path)
    rt = TeamRuntime(cfg, sc)
    resp = rt.base_params.guard_response
    assert resp is not None and resp.tick_s == 1.0 / cfg.plan_rate_hz
    assert resp.latency_s == pytest.approx(0.1 * cfg.speed_factor)
    slow = run_config_from_dict(data | {"companion": {"plan_rate_hz": 1.0}},
                                base_dir=tmp_path)
    with pytest.raises(ConfigError) as info:
        TeamRuntime(slow, sc)
    assert info.value.path == "companion.plan_rate_hz"
    assert "ΔT" in info.value.reason


def test_a_guarded_run_faster_than_validated_is_warned_of(tmp_path: Path, caplog) -> None:
    import dataclasses

    from companion.runtime.live_guard import GUARD_SPEED_FACTOR_MAX
    from companion.runtime.team import TeamRuntime
    from companion.scenario import load_scenario

    guarded = load_scenario(ROOT / "configs" / "scenarios" / "paper-6.3.toml")  # default
    assert guarded.avoidance.escape_guard
    sc = dataclasses.replace(guarded, avoidance=dataclasses.replace(
        guarded.avoidance, escape_guard=False, close_creases=False))
    ids = [{"id": u.id, "url": f"udpin://127.0.0.1:{14600 + k}", "sysid": k + 1}
           for k, u in enumerate(sc.uavs)]
    for factor, scenario, warned in ((GUARD_SPEED_FACTOR_MAX, guarded, False),
                                     (2 * GUARD_SPEED_FACTOR_MAX, guarded, True),
                                     (2 * GUARD_SPEED_FACTOR_MAX, sc, False)):
        caplog.clear()
        data = _base(tmp_path) | {"vehicle": ids,
                                  "mission": {"scenario": "s.toml", "speed_factor": factor}}
        TeamRuntime(run_config_from_dict(data, base_dir=tmp_path), scenario)
        assert ("validated live up to speed factor" in caplog.text) is warned, factor
