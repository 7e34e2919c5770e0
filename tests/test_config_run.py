"""`companion run --config BROKEN` as a real process: exit 78, one line per error, no traceback.

test_config.py checks the messages in-process and through `check-config`; this runs the
service entry point itself (what systemd starts, with RestartPreventExitStatus=78), including
the checks only `run` makes (a link is required, the signing key file's mode). All cases run
as concurrent processes to keep the wall time to about one interpreter start-up.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

EX_CONFIG = 78
VEHICLE = """
[[vehicle]]
system_id = {sysid}
link = "{link}"
goal = {{ east_m = 100.0, north_m = 0.0, up_m = 10.0 }}
"""
GOOD_LINK = "udpout:127.0.0.1:14550"


def vehicle(sysid: int = 1, link: str = GOOD_LINK, extra: str = "") -> str:
    return VEHICLE.format(sysid=sysid, link=link) + extra


def cases(tmp: Path) -> dict[str, tuple[Path, list[str]]]:
    """name -> (config path, the keys the error lines must name, in any order)."""
    key = tmp / "loose.key"
    key.write_bytes(os.urandom(32))
    key.chmod(0o644)
    texts = {
        "unknown_key": ("[planner]\nwarning_band_mm = 1\n" + vehicle(),
                        ["planner.warning_band_mm"]),
        "wrong_type": ("[daemon]\nauto_takeoff = 1\n" + vehicle(), ["daemon.auto_takeoff"]),
        "duplicate_sysid": (vehicle(1) + vehicle(1, "udpout:127.0.0.1:14551") + vehicle(1),
                            ["vehicle[2].system_id"]),
        "bad_link": (vehicle(link="udp-nowhere"), ["vehicle[0].link"]),
        "no_link": (VEHICLE.replace('link = "{link}"\n', "").format(sysid=1),
                    ["vehicle[0].link"]),
        "loose_key_file": (vehicle(extra=f'signing_key_file = "{key}"\nsigning_required = true\n'),
                           ["vehicle[0].signing_key_file"]),
        "several": ("[planner]\nwarning_band_mm = 1\n[daemon]\nauto_takeoff = 1\n"
                    + vehicle(1, "udp-nowhere") + vehicle(2) + vehicle(2),
                    ["planner.warning_band_mm", "daemon.auto_takeoff", "vehicle[0].link",
                     "vehicle[2].system_id"]),
    }
    out: dict[str, tuple[Path, list[str]]] = {}
    for name, (text, keys) in texts.items():
        p = tmp / f"{name}.toml"
        p.write_text(text)
        out[name] = (p, keys)
    out["missing_file"] = (tmp / "nope.toml", [])
    return out


def test_broken_configs_exit_78_one_line_per_error(tmp_path: Path) -> None:
    todo = cases(tmp_path)
    procs = {
        name: subprocess.Popen(
            [sys.executable, "-m", "companion", "run", "--config", str(path)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for name, (path, _) in todo.items()
    }
    results = {name: (p.wait(timeout=30), *p.communicate()) for name, p in procs.items()}
    for name, (rc, out, err) in results.items():
        path, keys = todo[name]
        assert rc == EX_CONFIG, (name, rc, err)
        assert "Traceback" not in err and out == "", (name, err)
        lines = err.strip().splitlines()
        if name == "missing_file":
            assert lines == [f"{path}: cannot read: No such file or directory"]
            continue
        assert len(lines) == len(keys), (name, lines)  # one line per error, nothing else
        for line in lines:
            assert re.match(rf"^{re.escape(str(path))}(:\d+)?: [a-z_\[\]0-9.]+: .+", line), line
        named = sorted(line.split(": ")[1] for line in lines)
        assert named == sorted(keys), (name, lines)
    loose = results["loose_key_file"][2]
    assert "0644" in loose and "chmod 0600" in loose
    assert "is required for companion run" in results["no_link"][2]
