"""Polygon obstacles, the fence and exclusion zones in the config: read once, checked once, exit 78."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion import config as cfgmod
from companion.cli import EX_CONFIG
from companion.errors import ConfigErrors
from companion.geodesy import EnuFrame
from companion.scenario import obstacles_of, scenario_of

VEHICLE = """
[[vehicle]]
system_id = 1
start = { east_m = 0.0, north_m = 0.0 }
goal = { east_m = 500.0, north_m = 0.0 }
"""
SQUARE = ('polygon = [{ east_m = 200, north_m = -50 }, { east_m = 300, north_m = -50 }, '
          '{ east_m = 300, north_m = 50 }, { east_m = 200, north_m = 50 }]\n')
BOW = ('polygon = [{ east_m = 200, north_m = -50 }, { east_m = 300, north_m = 50 }, '
       '{ east_m = 300, north_m = -50 }, { east_m = 200, north_m = 50 }]\n')
ORIGIN = "[origin]\nlat_deg = -35.363261\nlon_deg = 149.165230\nalt_m = 584.0\n"


def errors_of(text: str) -> list[str]:
    with pytest.raises(ConfigErrors) as exc:
        cfgmod.parse_config(text, "f.toml")
    return [e.one_line() for e in exc.value.errors]


def test_polygon_obstacle_fence_and_exclusions_are_read() -> None:
    text = (VEHICLE + "\n[[obstacle]]\nname = \"block\"\n" + SQUARE
            + "\n[[obstacle]]\ncenter = { east_m = 250, north_m = 200 }\ndanger_radius_m = 20\n"
            + "\n[fence]\ncenter = { east_m = 250, north_m = 0 }\nradius_m = 400\n"
            + "\n[[fence.exclusion]]\ncenter = { east_m = 400, north_m = -200 }\nradius_m = 30\n"
            + "\n[[fence.exclusion]]\n"
            + SQUARE.replace("200", "100").replace("300", "150").replace("-50", "100")
              .replace("50 }", "150 }"))
    cfg = cfgmod.parse_config(text, "f.toml")
    g = cfg.geometry
    assert [p.name for p in g.polygons] == ["block"]
    assert len(cfg.obstacles) == 1  # the circle; the polygon is geometry
    assert g.fence is not None and g.fence.radius_m == 400.0
    assert len(g.exclusions) == 2
    sc = scenario_of(cfg)
    assert sc.obstacles.m == 2  # the circle and the circular exclusion zone
    assert sc.obstacle_names == ("o1", "x1")
    assert len(sc.shapes.polygons) == 2 and sc.shapes.fence is not None
    np.testing.assert_allclose(sc.shapes.polygons[0][0], [200.0, -50.0])


def test_lat_lon_vertices_need_the_origin_and_resolve_in_it() -> None:
    geo = ('polygon = [{ lat_deg = -35.3630, lon_deg = 149.1680 }, '
           '{ lat_deg = -35.3630, lon_deg = 149.1690 }, { lat_deg = -35.3620, lon_deg = 149.1690 }]\n')
    lines = errors_of(VEHICLE + "\n[[obstacle]]\n" + geo)
    assert any(": origin: positions given as lat/lon need an explicit origin" in ln for ln in lines)
    cfg = cfgmod.parse_config(ORIGIN + VEHICLE + "\n[[obstacle]]\n" + geo, "f.toml")
    v = scenario_of(cfg).shapes.polygons[0]
    assert v.shape == (3, 2)
    assert 245.0 < v[0, 0] < 255.0  # about 250 m east of the origin


@pytest.mark.parametrize(
    ("snippet", "key", "fragment"),
    [
        ("\n[[obstacle]]\n" + BOW, "obstacle[0].polygon", "not a simple polygon (Self-intersection"),
        ("\n[[obstacle]]\npolygon = [{ east_m = 1, north_m = 2 }, { east_m = 3, north_m = 2 }]\n",
         "obstacle[0].polygon", "at least 3 vertices, got 2"),
        ("\n[[obstacle]]\n" + SQUARE.replace("-50 }", "-50 }", 1) + "danger_radius_m = 3\n",
         "obstacle[0].danger_radius_m", "not allowed with polygon"),
        ("\n[[obstacle]]\n" + SQUARE.replace("east_m = 200", "east_m = -50"),
         "vehicle[0].start", "inside obstacle[0].polygon"),
        ("\n[[obstacle]]\ncenter = { east_m = 490, north_m = 0 }\ndanger_radius_m = 20\n",
         "vehicle[0].goal", "inside obstacle[0]"),
        ("\n[fence]\ncenter = { east_m = 0, north_m = 0 }\nradius_m = 300\n",
         "vehicle[0].goal", "outside the fence"),
        ("\n[fence]\n" + BOW, "fence.polygon", "not a simple polygon"),
        ("\n[fence]\nradius_m = 300\n", "fence.center", "is required"),
        ("\n[fence]\ncenter = { east_m = 0, north_m = 0 }\nradius_m = 900\n"
         "\n[[fence.exclusion]]\ncenter = { east_m = 0, north_m = 0 }\nradius_m = 5\n",
         "vehicle[0].start", "inside fence.exclusion[0]"),
        ("\n[fence]\ncenter = { east_m = 0, north_m = 0 }\nradius_m = 900\nheight_m = 3\n",
         "fence.height_m", "unknown key"),
        ("\n[fence]\nheight_m = 3\n[[fence.exclusion]]\ncenter = { east_m = 0, north_m = 90 }\n"
         "radius_m = 5\n", "fence.height_m", "unknown key"),
    ],
)
def test_geometry_errors_name_file_key_and_line(snippet: str, key: str, fragment: str) -> None:
    lines = errors_of(VEHICLE + snippet)
    hit = [line for line in lines if f": {key}: " in line]
    assert hit, lines
    assert fragment in hit[0], hit[0]
    assert re.match(r"^f\.toml:\d+: ", hit[0]), hit[0]


def test_bad_polygon_exits_78_with_one_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(VEHICLE + "\n[[obstacle]]\n" + BOW)
    p = subprocess.run([sys.executable, "-m", "companion", "check-config", str(path)],
                       capture_output=True, text=True, check=False)
    assert p.returncode == EX_CONFIG == 78
    assert p.stderr.strip().splitlines() == [
        f"{path}:8: obstacle[0].polygon: not a simple polygon (Self-intersection[250 0])"]


def test_circles_alone_resolve_as_before() -> None:
    cfg = cfgmod.parse_config(VEHICLE + "\n[[obstacle]]\ncenter = { east_m = 250, north_m = 200 }\n"
                              "danger_radius_m = 20\n", "f.toml")
    assert cfg.geometry.empty
    sc = scenario_of(cfg)
    assert obstacles_of(cfg, EnuFrame(sc.origin)).m == 1 and sc.shapes.empty
