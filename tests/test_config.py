"""Config: every key validated, one line per error naming file, key and line; exit 78."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion import config as cfgmod
from companion.cli import EX_CONFIG, main
from companion.errors import ConfigErrors

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "config" / "companion.example.toml"
MINIMAL = """
[[vehicle]]
system_id = 1
goal = { east_m = 100.0, north_m = 0.0 }
"""


def errors_of(text: str) -> list[str]:
    with pytest.raises(ConfigErrors) as exc:
        cfgmod.parse_config(text, "f.toml")
    return [e.one_line() for e in exc.value.errors]


def test_minimal_config_gets_table1_defaults() -> None:
    cfg = cfgmod.parse_config(MINIMAL, "f.toml")
    p = cfg.planner
    assert (p.danger_radius_m, p.warning_band_m, p.obstacle_warning_band_m) == (15.0, 100.0, 50.0)
    assert (p.min_speed_mps, p.max_speed_mps, p.max_accel_mps2, p.max_turn_deg) == (5.0, 10.0, 3.0, 30.0)
    assert cfg.origin is None
    assert cfg.vehicles[0].goal.enu == (100.0, 0.0, 0.0)


def test_every_example_file_is_valid() -> None:
    for path in [EXAMPLE, *sorted((ROOT / "config" / "scenarios").glob("*.toml"))]:
        cfgmod.load_config(path)


def test_example_documents_every_key() -> None:
    text = EXAMPLE.read_text()
    keys = set(re.findall(r"^\s*#?\s*([a-z_0-9]+)\s*=", text, re.M))
    keys |= set(re.findall(r"\b([a-z_0-9]+)\s*=", text))
    keys |= {h.rsplit(".", 1)[-1] for h in re.findall(r"^\[+([a-z_.]+)\]+", text, re.M)}
    classes = (cfgmod.PlannerConfig, cfgmod.DaemonConfig, cfgmod.StubConfig, cfgmod.SwarmConfig,
               cfgmod.SimConfig, cfgmod.FaultConfig, cfgmod.VehicleConfig, cfgmod.ObstacleConfig,
               cfgmod.ZoneConfig, cfgmod.StatusConfig, cfgmod.TrafficConfig, cfgmod.AdsbSimConfig)
    for cls in classes:
        for f in dataclasses.fields(cls):
            assert f.name in keys, f"{cls.__name__}.{f.name} missing from the example config"


@pytest.mark.parametrize(
    ("snippet", "key", "fragment"),
    [
        ("[planner]\ndanger_radius_m = -1.0\n", "planner.danger_radius_m", "> 0"),
        ("[planner]\nmax_turn_deg = 0\n", "planner.max_turn_deg", "> 0"),
        ("[planner]\nmax_turn_deg = 181\n", "planner.max_turn_deg", "<= 180"),
        ("[planner]\nmin_speed_mps = 12.0\n", "planner.min_speed_mps", "<= max_speed_mps"),
        ("[planner]\nwarning_band_m = \"wide\"\n", "planner.warning_band_m", "expected a number"),
        ("[planner]\nwarning_band_mm = 1\n", "planner.warning_band_mm", "unknown key"),
        ("[planner]\nobstacle_form = \"round\"\n", "planner.obstacle_form", "expected one of"),
        ("[planner]\ngoal_tight_margin_m = -5\n", "planner.goal_tight_margin_m", ">= 0"),
        ("[planner]\ngoal_give_way = \"yes\"\n", "planner.goal_give_way", "true or false"),
        ("[daemon]\nauto_takeoff = 1\n", "daemon.auto_takeoff", "true or false"),
        ("[[obstacle]]\ncenter = { east_m = 1, north_m = 2 }\ndanger_radius_m = 0\n",
         "obstacle[0].danger_radius_m", "> 0"),
        ("[swarm]\nenabled = true\n", "origin", "explicit origin"),
        ("[origin]\nlat_deg = 91.0\nlon_deg = 0.0\nalt_m = 0.0\n", "origin.lat_deg", "<= 90"),
    ],
)
def test_invalid_values_name_file_key_and_line(snippet: str, key: str, fragment: str) -> None:
    lines = errors_of(MINIMAL + snippet)
    hit = [line for line in lines if f": {key}: " in line]
    assert hit, lines
    assert fragment in hit[0]
    assert re.match(r"^f\.toml:\d+: ", hit[0]), hit[0]


def test_duplicate_system_ids_and_bad_link_are_errors() -> None:
    text = MINIMAL + MINIMAL + MINIMAL.replace("system_id = 1", 'system_id = 1\nlink = "udp-nowhere"')
    lines = errors_of(text)
    assert [line for line in lines if "duplicate" in line] == [
        "f.toml:7: vehicle[1].system_id: duplicate system id 1 (also vehicle[0])"]
    assert any("vehicle[2].link: expected udpin:HOST:PORT" in line for line in lines)


def link_vehicle(sysid: int, link: str) -> str:
    return (f'[[vehicle]]\nsystem_id = {sysid}\nlink = "{link}"\n'
            "goal = { east_m = 100.0, north_m = 0.0 }\n")


def test_same_system_id_on_two_links_is_two_vehicles() -> None:
    text = link_vehicle(1, "udpin:127.0.0.1:14550") + link_vehicle(1, "udpin:127.0.0.1:14551") \
        + link_vehicle(2, "udpin:127.0.0.1:14550")
    cfg = cfgmod.parse_config(text, "f.toml")
    assert len(cfg.vehicles) == 3
    assert cfg.vehicle_ids() == (1, 257, 2)  # 256 * link index + system id: unique, stable


def test_same_system_id_on_one_link_is_one_line_error() -> None:
    # The same link written two ways (udp: is udpin:) is still one link.
    text = link_vehicle(1, "udpin:0.0.0.0:14550") + link_vehicle(2, "udpin:0.0.0.0:14551") \
        + link_vehicle(1, "udp:0.0.0.0:14550")
    lines = errors_of(text)
    assert lines == ["f.toml:10: vehicle[2].system_id: duplicate system id 1 on "
                     "udpin:0.0.0.0:14550 (also vehicle[0])"]


def test_unique_system_ids_keep_their_own_id() -> None:
    text = link_vehicle(7, "udpin:127.0.0.1:14550") + link_vehicle(3, "udpout:127.0.0.1:14551")
    assert cfgmod.parse_config(text, "f.toml").vehicle_ids() == (7, 3)


def test_swarm_mode_needs_system_ids_unique_across_links() -> None:
    text = ("[origin]\nlat_deg = 47.0\nlon_deg = 8.0\nalt_m = 400.0\n[swarm]\nenabled = true\n"
            "tls = false\n" + link_vehicle(1, "udpin:127.0.0.1:14550")
            + link_vehicle(1, "udpin:127.0.0.1:14551"))
    lines = [line for line in errors_of(text) if "duplicate" in line]
    assert len(lines) == 1 and "vehicle[1].system_id" in lines[0] and "swarm" in lines[0]


def test_line_numbers_point_at_the_key() -> None:
    text = MINIMAL + "\n[planner]\n# comment\nmax_speed_mps = -3\n"
    (line,) = errors_of(text)
    want = text.splitlines().index("max_speed_mps = -3") + 1
    assert line.startswith(f"f.toml:{want}: planner.max_speed_mps:")


def test_not_toml_is_one_line() -> None:
    (line,) = errors_of("[[vehicle]\nsystem_id = ")
    assert line.startswith("f.toml:1: not valid TOML")


def test_check_config_prints_ok_or_exits_78(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "good.toml"
    good.write_text(MINIMAL)
    assert main(["check-config", str(good)]) == 0
    assert capsys.readouterr().out.strip() == "ok"
    bad = tmp_path / "bad.toml"
    bad.write_text(MINIMAL + "[planner]\nmax_turn_deg = 720\n")
    assert main(["check-config", str(bad)]) == EX_CONFIG
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"{bad}:6: planner.max_turn_deg: expected a value <= 180, got 720"]


def test_missing_file_is_one_line_without_traceback(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "companion", "check-config", str(tmp_path / "nope.toml")],
                       capture_output=True, text=True, check=False)
    assert r.returncode == EX_CONFIG
    assert "Traceback" not in r.stderr
    assert r.stderr.strip() == f"{tmp_path / 'nope.toml'}: cannot read: No such file or directory"


# -- property: any broken example gives one-line errors and never a traceback -----------------

_EXAMPLE_DATA = tomllib.loads(EXAMPLE.read_text())
_SCALARS = [
    (section, key)
    for section, table in _EXAMPLE_DATA.items()
    if isinstance(table, dict)
    for key, value in table.items()
    if not isinstance(value, dict)
]
_BAD_VALUES = ['"text"', "-1e9", "1e9", "true", "[1, 2]", "{ a = 1 }", "nan", "inf", "-0.0", "0"]


def _render(data: dict[str, object]) -> str:
    def val(v: object) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + " }"
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    out = []
    for section, table in data.items():
        if isinstance(table, list):
            for item in table:
                out.append(f"[[{section}]]")
                out += [f"{k} = {val(v)}" for k, v in item.items()]
        else:
            assert isinstance(table, dict)
            out.append(f"[{section}]")
            out += [f"{k} = {val(v)}" for k, v in table.items()]
    return "\n".join(out) + "\n"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    target=st.sampled_from(_SCALARS),
    bad=st.sampled_from(_BAD_VALUES),
    extra=st.booleans(),
)
def test_broken_configs_give_one_line_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], target: tuple[str, str], bad: str, extra: bool
) -> None:
    section, key = target
    text = _render({k: v for k, v in _EXAMPLE_DATA.items() if k in ("origin", "planner", "daemon",
                                                                    "stub", "swarm", "sim")})
    text = re.sub(rf"(\[{section}\]\n(?:.*\n)*?){key} = .*\n", rf"\g<1>{key} = {bad}\n", text, count=1)
    if extra:
        text += "[sim]\nbogus_key_s = 1\n" if "[sim]" not in text else ""
        text = text.replace("[sim]\n", "[sim]\nbogus_key_s = 1\n", 1)
    text += MINIMAL
    path = tmp_path / "broken.toml"
    path.write_text(text)
    code = main(["check-config", str(path)])
    captured = capsys.readouterr()
    if code == 0:
        # Some substitutions are legal values (e.g. 0 for a non-negative field).
        cfgmod.load_config(path)
        return
    assert code == EX_CONFIG
    lines = captured.err.strip().splitlines()
    assert lines
    for line in lines:
        assert line.startswith(f"{path}"), line
        assert "Traceback" not in line
        assert re.match(rf"^{re.escape(str(path))}(:\d+)?: [a-z_\[\]0-9.]+: .+", line), line
