"""[service] configuration: the example file loads; each bad key gives one ConfigError naming it."""
import pathlib

import pytest

from hrstereo.errors import ConfigError
from hrstereo.service.config import config_from_dict, load_config, parse_size

EXAMPLE = pathlib.Path(__file__).resolve().parents[2] / "systemd" / "config.example.toml"
CAMERAS = {"left": {"backend": "pylon", "index": 0}, "right": {"backend": "pylon", "index": 1}}


def _cfg(**tables):
    data = {"camera": dict(CAMERAS)}
    for name, table in tables.items():
        data.setdefault(name, {}).update(table)
    return config_from_dict(data)


def test_example_file_loads(tmp_path):
    calib = tmp_path / "calib.yaml"
    calib.write_text("%YAML:1.0\n")
    text = EXAMPLE.read_text().replace("/etc/hrstereo/calib.yaml", str(calib))
    (tmp_path / "c.toml").write_text(text)
    c = load_config(tmp_path / "c.toml")
    assert c.service.queue_policy == "newest-first"
    assert c.disk.derived_min_free == 2 * 2**30 and c.disk.capture_min_free == 512 * 2**20
    assert c.camera.left == {"backend": "pylon", "serial": "40000001"}
    assert c.pipeline.calibration == str(calib)


def test_defaults():
    c = _cfg()
    assert c.service.queue_size == 4 and c.trigger.port == "/dev/ttyACM0"
    assert str(c.data_dir) == "/var/lib/hrstereo"


@pytest.mark.parametrize("text, value", [("2GiB", 2 * 2**30), ("500MB", 500 * 10**6),
                                         ("1.5 KiB", 1536), (4096, 4096), ("5%", 0.05)])
def test_parse_size(text, value):
    assert parse_size(text, "k") == value


@pytest.mark.parametrize("text", ["2 parsecs", "-1", "0%", "150%", True, -5, 1.5])
def test_error_parse_size(text):
    with pytest.raises(ConfigError, match="k must be a size"):
        parse_size(text, "k")


@pytest.mark.parametrize("tables, match", [
    ({"service": {"queue_sise": 3}}, r"Invalid field 'queue_sise' in \[service\]"),
    ({"service": {"queue_size": 0}}, r"\[service\] queue_size must be in"),
    ({"service": {"queue_size": 2.5}}, r"\[service\] queue_size must be an integer"),
    ({"service": {"queue_policy": "lifo"}}, r"\[service\] queue_policy must be one of"),
    ({"service": {"raw_format": "jpg"}}, r"\[service\] raw_format must be one of"),
    ({"service": {"process": "yes"}}, r"\[service\] process must be true or false"),
    ({"service": {"stop_timeout": 0}}, r"\[service\] stop_timeout must be in \(0"),
    ({"disk": {"derived_min_free": "1GiB", "capture_min_free": "2GiB"}},
     r"derived_min_free must be above capture_min_free"),
    ({"disk": {"capture_min_free": 0, "derived_min_free": 10}}, r"capture_min_free must be above 0"),
    ({"trigger": {"rate_hz": 0}}, r"\[trigger\] rate_hz must be in \(0"),
    ({"trigger": {"port": 3}}, r"\[trigger\] port must be a device path"),
    ({"camera": {"source": "Line9"}}, r"\[camera\] source must be one of"),
    ({"camera": {"pairing": "arrival"}}, r"\[camera\] pairing must be one of"),
    ({"camera": {"left": {"backend": "gopro"}}}, r"\[camera.left\] backend must be one of"),
    ({"pipeline": {"model": "/nonexistent.onnx"}}, r"\[pipeline\] model: no such file"),
    ({"pipeline": {"params": 3}}, r"\[pipeline.params\] must be a table"),
    ({"pipeline": {"outputs": ["disparity", "cloud.ply"]}},
     r"\[pipeline\] outputs / float_format: unknown output 'cloud.ply'"),
    ({"pipeline": {"float_format": "exr"}}, r"\[pipeline\] outputs / float_format: .*pfm"),
    ({"logging": {}}, r"Invalid table \[logging\]"),
])
def test_error_bad_key(tables, match):
    with pytest.raises(ConfigError, match=match):
        _cfg(**tables)


def test_error_missing_camera():
    with pytest.raises(ConfigError, match=r"\[camera\] is missing"):
        config_from_dict({})
    with pytest.raises(ConfigError, match=r"\[camera.right\] is missing"):
        config_from_dict({"camera": {"left": CAMERAS["left"]}})


def test_error_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read configuration"):
        load_config(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[service\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    bad.write_text('[camera.left]\nbackend="pylon"\n[camera.right]\nbackend="pylon"\n'
                   '[service]\nqueue_size = -1\n')
    with pytest.raises(ConfigError, match=r"bad.toml: \[service\] queue_size"):
        load_config(bad)


@pytest.mark.parametrize("left, right, match", [
    # before: both opened the first camera found, and "pairs" were one camera twice
    ({"backend": "pylon"}, {"backend": "pylon"}, r"\[camera.left\] needs serial \(or index\)"),
    ({"backend": "pylon", "serial": "40000001"}, {"backend": "harvesters"},
     r"\[camera.right\] needs serial"),
    ({"backend": "pylon", "serial": "40000001"}, {"backend": "pylon", "serial": 40000001},
     r"name the same camera \(serial = '40000001'\)"),
    ({"backend": "pylon", "index": 0}, {"backend": "pylon", "index": 0},
     r"name the same camera \(index = 0\)"),
    ({"backend": "opencv", "device": 0}, {"backend": "opencv"}, r"name the same camera"),
])
def test_each_side_names_its_own_camera(left, right, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict({"camera": {"left": left, "right": right}})


def test_replays_of_one_folder_are_two_sides():
    cfg = config_from_dict({"camera": {"left": {"backend": "replay", "path": "/data/a"},
                                       "right": {"backend": "replay", "path": "/data/a"}}})
    assert cfg.camera.left == cfg.camera.right


def test_two_harvesters_producers_may_each_have_index_0():
    cfg = config_from_dict({"camera": {
        "left": {"backend": "harvesters", "index": 0, "cti": "/opt/a.cti"},
        "right": {"backend": "harvesters", "index": 0, "cti": "/opt/b.cti"}}})
    assert cfg.camera.left["cti"] != cfg.camera.right["cti"]
