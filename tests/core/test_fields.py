"""Environment fields: shapes, darkest points, rasters, their config errors, and a core that reads no file."""

import ast
from pathlib import Path

import numpy as np
import pytest

import shiner_uav.core
from shiner_uav.config import ConfigError
from shiner_uav.core.fields import RasterField, build_field, field_spec
from shiner_uav.field_files import field_from_config, load_field


def test_cone_is_the_distance_to_rho():
    f = field_from_config({"kind": "cone", "centre_ne_m": [1.0, 2.0]})
    np.testing.assert_allclose(f.brightness(np.array([[4.0, 6.0], [1.0, 2.0]])), [5.0, 0.0])
    np.testing.assert_array_equal(f.darkest_ne_m, [1.0, 2.0])


def test_dark_spot_is_smooth_and_darkest_at_centre():
    f = field_from_config({"kind": "dark_spot", "centre_ne_m": [0, 0], "width_m": 2.0, "depth": 0.8, "ambient": 1.0})
    b = f.brightness(np.array([[0.0, 0.0], [2.0, 0.0], [100.0, 0.0]]))
    np.testing.assert_allclose(b, [0.2, 1 - 0.8 * np.exp(-0.5), 1.0])


def test_spots_darkest_is_the_deepest_well():
    f = load_field("two-spots")
    np.testing.assert_allclose(f.darkest_ne_m, [0.4, 0.4], atol=0.02)
    shallow, deep = f.brightness(np.array([[-0.3, -0.3], [0.4, 0.4]]))
    assert deep < shallow < 1.0


def test_raster_npy_bilinear_and_row_zero_is_north(tmp_path):
    values = np.array([[0.0, 1.0], [2.0, 3.0]])  # row 0 north, row 1 south
    np.save(tmp_path / "map.npy", values)
    f = field_from_config({"kind": "raster", "path": "map.npy", "cell_m": 10.0, "north_west_ne_m": [10.0, 0.0]}, base_dir=tmp_path)
    pts = np.array([[10.0, 0.0], [0.0, 0.0], [5.0, 5.0], [10.0, 10.0], [50.0, 50.0]])
    np.testing.assert_allclose(f.brightness(pts), [0.0, 2.0, 1.5, 1.0, 1.0])
    np.testing.assert_array_equal(f.darkest_ne_m, [10.0, 0.0])


def test_raster_image(tmp_path):
    from PIL import Image

    pixels = np.full((3, 3), 255, dtype=np.uint8)
    pixels[1, 2] = 0
    Image.fromarray(pixels).save(tmp_path / "map.png")
    f = field_from_config({"kind": "raster", "path": "map.png", "cell_m": 1.0, "scale": 2.0}, base_dir=tmp_path)
    np.testing.assert_allclose(f.darkest_ne_m, [-1.0, 2.0])
    assert f.brightness(np.array([[-1.0, 2.0]]))[0] == pytest.approx(0.0)
    assert f.brightness(np.array([[0.0, 0.0]]))[0] == pytest.approx(2.0)


@pytest.mark.parametrize(
    "table, named",
    [
        ({"kind": "cone", "slope": -1}, "slope"),
        ({"kind": "cone", "centre": [0, 0]}, "centre"),
        ({"kind": "volcano"}, "volcano"),
        ({"slope": 1}, "kind"),
        ({"kind": "spots", "spots": []}, "spots"),
        ({"kind": "raster", "path": "missing.npy", "cell_m": 1.0}, "missing.npy"),
        ({"kind": "dark_spot", "width_m": float("nan")}, "width_m"),
    ],
)
def test_bad_field_config_names_the_problem(table, named):
    with pytest.raises(ConfigError, match=named):
        field_from_config(table)


def test_malformed_toml_is_a_config_error(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[field\nkind = 'cone'")
    with pytest.raises(ConfigError, match="malformed TOML"):
        load_field(path)


def test_core_builds_a_raster_from_values_without_a_file():
    spec = field_spec({"kind": "raster", "path": "never-read.npy", "cell_m": 2.0, "scale": 3.0, "offset": 1.0})
    assert isinstance(spec, RasterField)
    f = build_field(spec, np.array([[1.0, 0.0], [1.0, 1.0]]))
    np.testing.assert_array_equal(f.darkest_ne_m, [0.0, 2.0])
    assert f.brightness(np.array([[0.0, 2.0]]))[0] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="needs its values"):
        build_field(spec)
    with pytest.raises(ValueError, match="NaN"):
        build_field(spec, np.array([[np.nan, 0.0], [0.0, 0.0]]))


def test_raster_of_the_wrong_shape_names_the_file(tmp_path):
    np.save(tmp_path / "flat.npy", np.zeros(5))
    with pytest.raises(ConfigError, match="flat.npy.*2-D"):
        field_from_config({"kind": "raster", "path": "flat.npy", "cell_m": 1.0}, base_dir=tmp_path)


READS_FILES = {"pathlib", "io", "os", "shutil", "tomllib", "tomli", "PIL", "imageio", "json", "csv", "pickle"}
FILE_NAMES = {"load_toml", "resolve", "config_dir", "open", "load", "loadtxt", "fromfile", "genfromtxt",
              "read_text", "read_bytes", "save", "savez", "savetxt", "write_text", "write_bytes"}


def test_core_reads_and_writes_no_files():
    """shiner_uav/core: no module that touches files is imported, no file function is called."""
    for path in Path(shiner_uav.core.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    assert alias.name.split(".")[0] not in READS_FILES, f"{path.name} imports {alias.name}"
            elif isinstance(node, ast.ImportFrom) and node.module:
                assert node.module.split(".")[0] not in READS_FILES, f"{path.name} imports {node.module}"
                bad = {a.name for a in node.names} & FILE_NAMES
                assert not bad, f"{path.name} imports {bad} from {node.module}"
            elif isinstance(node, ast.Call):
                func = node.func
                name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
                assert name not in FILE_NAMES, f"{path.name}:{node.lineno} calls {name}()"
