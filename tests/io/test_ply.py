"""PLY and point-file reading: files written by hand (struct, text), not by write_ply."""
import struct

import numpy as np
import pytest

from hrstereo.errors import ConfigError
from hrstereo.io import read_ply, read_points, write_ply

PTS = np.array([[0.5, -1.25, 3.0], [1e-3, 2.0, 7.5], [-4.0, 0.0, 1.0]])
RGB = np.array([[255, 0, 10], [1, 2, 3], [128, 64, 32]], np.uint8)


def _write(path, header, body=b""):
    path.write_bytes(header.encode("ascii") + body)
    return path


class TestReadPly:
    def test_round_trip_with_scalars(self, tmp_path):
        write_ply(tmp_path / "c.ply", PTS, RGB, scalars={"error": np.array([0.1, np.nan, 2])})
        pts, cols = read_ply(tmp_path / "c.ply")
        assert pts.dtype == np.float32 and cols.dtype == np.uint8
        np.testing.assert_array_equal(pts, PTS.astype(np.float32))
        np.testing.assert_array_equal(cols, RGB)
        assert b"property float error\n" in (tmp_path / "c.ply").read_bytes()[:400]

    def test_ascii_with_extra_properties_faces_and_crlf(self, tmp_path):
        head = ("ply\r\nformat ascii 1.0\r\ncomment scanner export\r\nelement vertex 3\r\n"
                "property double x\r\nproperty double y\r\nproperty double z\r\n"
                "property float nx\r\nproperty uchar red\r\nproperty uchar green\r\n"
                "property uchar blue\r\nproperty float intensity\r\n"
                "element face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n")
        lines = "".join(f"{x!r} {y!r} {z!r} 0.5 {r} {g} {b} 7\r\n"
                        for (x, y, z), (r, g, b) in zip(PTS.tolist(), RGB.tolist()))
        pts, cols = read_ply(_write(tmp_path / "a.ply", head + lines + "3 0 1 2\r\n"))
        assert pts.dtype == np.float64
        np.testing.assert_array_equal(pts, PTS)
        np.testing.assert_array_equal(cols, RGB)

    def test_big_endian_doubles_without_colour_after_another_element(self, tmp_path):
        head = ("ply\nformat binary_big_endian 1.0\nelement camera 1\nproperty float fx\n"
                "property short id\nelement vertex 3\nproperty double x\nproperty double y\n"
                "property double z\nproperty ushort flags\nend_header\n")
        body = struct.pack(">fh", 3300.0, 7)
        body += b"".join(struct.pack(">dddH", *p, 9) for p in PTS)
        pts, cols = read_ply(_write(tmp_path / "b.ply", head, body))
        assert cols is None and pts.dtype == np.float64
        np.testing.assert_array_equal(pts, PTS)

    @pytest.mark.parametrize("kind, scale", [("ushort", 257), ("float", 1 / 255)])
    def test_wide_colours_become_8_bit(self, tmp_path, kind, scale):
        code = {"ushort": "H", "float": "f"}[kind]
        head = ("ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
                "property float y\nproperty float z\n"
                + "".join(f"property {kind} {c}\n" for c in ("red", "green", "blue"))
                + "end_header\n")
        body = b"".join(struct.pack("<fff" + code * 3, *p, *(c * scale for c in rgb))
                        for p, rgb in zip(PTS.tolist(), RGB.tolist()))
        _, cols = read_ply(_write(tmp_path / "w.ply", head, body))
        np.testing.assert_array_equal(cols, RGB)

    def test_empty_cloud_reads_as_empty(self, tmp_path):
        head = ("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                "property float z\nend_header\n")
        pts, cols = read_ply(_write(tmp_path / "e.ply", head))
        assert pts.shape == (0, 3) and cols is None

    def test_error_not_ply(self, tmp_path):
        with pytest.raises(ConfigError, match="not a PLY file"):
            read_ply(_write(tmp_path / "x.ply", "solid stl\n"))

    def test_error_no_end_header(self, tmp_path):
        with pytest.raises(ConfigError, match="no end_header"):
            read_ply(_write(tmp_path / "x.ply", "ply\nformat ascii 1.0\nelement vertex 1\n"))

    def test_error_bad_header_line(self, tmp_path):
        with pytest.raises(ConfigError, match="malformed PLY header line 'property quad x'"):
            read_ply(_write(tmp_path / "x.ply", "ply\nformat ascii 1.0\nelement vertex 1\n"
                                                "property quad x\nend_header\n"))

    def test_error_no_format(self, tmp_path):
        with pytest.raises(ConfigError, match="no 'format"):
            read_ply(_write(tmp_path / "x.ply", "ply\nelement vertex 0\nend_header\n"))

    def test_error_no_xyz(self, tmp_path):
        with pytest.raises(ConfigError, match="no z property"):
            read_ply(_write(tmp_path / "x.ply", "ply\nformat ascii 1.0\nelement vertex 1\n"
                                                "property float x\nproperty float y\n"
                                                "end_header\n1 2\n"))

    def test_error_truncated_binary(self, tmp_path):
        head = ("ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
                "property float y\nproperty float z\nend_header\n")
        with pytest.raises(ConfigError, match="truncated PLY file: 3 vertices in the header, room "
                                              "for 2 in its 24 bytes"):
            read_ply(_write(tmp_path / "t.ply", head, struct.pack("<6f", *PTS[:2].ravel())))

    @pytest.mark.parametrize("count, body, message", [
        (2, b"1 2 3\n4 five 6\n", "malformed ASCII PLY vertex data"),
        (2, b"1 2 3\n4 5\n", "malformed ASCII PLY vertex data"),
        (3, b"1 2 3\n4 5 6\n", "truncated PLY file: 3 vertices in the header, 2"),
    ])
    def test_error_ascii_data(self, tmp_path, count, body, message):
        head = (f"ply\nformat ascii 1.0\nelement vertex {count}\nproperty float x\n"
                "property float y\nproperty float z\nend_header\n")
        with pytest.raises(ConfigError, match=message):
            read_ply(_write(tmp_path / "a.ply", head, body))

    def test_error_list_in_vertex(self, tmp_path):
        head = ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                "property float z\nproperty list uchar float tags\nend_header\n")
        with pytest.raises(ConfigError, match="list properties"):
            read_ply(_write(tmp_path / "l.ply", head, b"1 2 3 1 4\n"))


class TestReadPoints:
    def test_npy(self, tmp_path):
        np.save(tmp_path / "p.npy", np.hstack([PTS, np.ones((3, 2))]).astype(np.float32))
        pts = read_points(tmp_path / "p.npy")
        assert pts.dtype == np.float32
        np.testing.assert_array_equal(pts, PTS.astype(np.float32))

    def test_npy_structured(self, tmp_path):
        a = np.zeros(3, [("x", "f8"), ("y", "f8"), ("z", "f8"), ("i", "u2")])
        a["x"], a["y"], a["z"] = PTS.T
        np.save(tmp_path / "s.npy", a)
        np.testing.assert_array_equal(read_points(tmp_path / "s.npy"), PTS)

    @pytest.mark.parametrize("sep", [" ", "\t", ","])
    def test_xyz(self, tmp_path, sep):
        text = "# x y z r g b\n" + "".join(sep.join(map(repr, p)) + f"{sep}1{sep}2{sep}3\n"
                                          for p in PTS.tolist())
        (tmp_path / "p.xyz").write_text(text)
        np.testing.assert_array_equal(read_points(tmp_path / "p.xyz"), PTS)

    def test_ply(self, tmp_path):
        write_ply(tmp_path / "c.ply", PTS)
        np.testing.assert_array_equal(read_points(tmp_path / "c.ply"), PTS.astype(np.float32))

    def test_error_unknown_suffix(self, tmp_path):
        with pytest.raises(ConfigError, match="unknown point cloud format '.pcd'"):
            read_points(tmp_path / "scan.pcd")

    def test_error_npy_shape(self, tmp_path):
        np.save(tmp_path / "p.npy", np.zeros((4, 2)))
        with pytest.raises(ConfigError, match=r"\(N, 3\)"):
            read_points(tmp_path / "p.npy")

    def test_error_xyz_malformed(self, tmp_path):
        (tmp_path / "p.xyz").write_text("1 2 3\n4 5\n")
        with pytest.raises(ConfigError, match="malformed .xyz"):
            read_points(tmp_path / "p.xyz")


@pytest.mark.parametrize("fmt", ["binary_little_endian", "ascii"])
def test_header_claiming_more_vertices_than_the_file_holds(tmp_path, fmt):
    # before: 10^12 vertices made numpy try to allocate 10.9 TiB
    p = tmp_path / "huge.ply"
    p.write_bytes(f"ply\nformat {fmt} 1.0\nelement vertex 1000000000000\nproperty float x\n"
                  "property float y\nproperty float z\nend_header\n".encode() + b"\0" * 120)
    with pytest.raises(ConfigError, match="truncated PLY file: 1000000000000 vertices in the "
                                          "header, room for 1?[0-9]+ in its 120 bytes"):
        read_ply(p)


def test_out_of_memory_is_one_line(tmp_path, monkeypatch, capsys):
    from hrstereo import cli
    from hrstereo.pipeline import files

    def oom(*a, **kw):
        raise MemoryError("Unable to allocate 2.7 GiB")
    monkeypatch.setattr(files, "load_pair", oom)
    rc = cli.main(["run", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "--out",
                   str(tmp_path / "o"), "--guide", "coarse"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "out of memory in hrstereo run (Unable to allocate 2.7 GiB)" in err[0]


def _header_and_body(path):
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    return data[:end].decode("ascii").splitlines(), data[end:]


def test_survey_coordinates_are_written_as_double(tmp_path):
    # UTM-sized coordinates: float32 steps there are 0.5 m; the file must keep millimetres
    rng = np.random.default_rng(1)
    pts = np.array([500_000.0, 5_000_000.0, 300.0]) + rng.uniform(0, 10, (50, 3))
    write_ply(tmp_path / "geo.ply", pts)
    head, body = _header_and_body(tmp_path / "geo.ply")
    assert "property double x" in head and "property double z" in head
    raw = np.frombuffer(body, np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"),
                                        ("r", "u1"), ("g", "u1"), ("b", "u1")]))
    np.testing.assert_array_equal(np.stack([raw["x"], raw["y"], raw["z"]], 1), pts)
    back, _ = read_ply(tmp_path / "geo.ply")
    assert back.dtype == np.float64 and np.abs(back - pts).max() < 1e-6
    write_ply(tmp_path / "near.ply", pts - pts.min(0))  # a camera-frame cloud stays float
    assert "property float x" in _header_and_body(tmp_path / "near.ply")[0]


def test_comments_and_pixel_coordinates(tmp_path):
    pts = np.array([[0, 0, 1], [1, 2, 3]], np.float32)
    write_ply(tmp_path / "c.ply", pts, comments=("units: metres", "frame: left camera"),
              pixels=np.array([[10, 20], [640, 479]]))
    head, body = _header_and_body(tmp_path / "c.ply")
    assert head[2:4] == ["comment units: metres", "comment frame: left camera"]
    assert "property ushort u" in head and "property ushort v" in head
    raw = np.frombuffer(body, np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"),
                                        ("g", "u1"), ("b", "u1"), ("u", "<u2"), ("v", "<u2")]))
    assert raw["u"].tolist() == [10, 640] and raw["v"].tolist() == [20, 479]
    back, _ = read_ply(tmp_path / "c.ply")  # the reader skips what it does not use
    np.testing.assert_array_equal(back, pts)
    with pytest.raises(ValueError, match="one line"):
        write_ply(tmp_path / "x.ply", pts, comments=("two\nlines",))


def test_leica_faro_pts_with_a_count_line(tmp_path):
    # "N" on the first line, then x y z intensity r g b: once a raw numpy error
    pts = np.array([[1.5, 2.0, -0.25], [412345.125, 5432109.5, 210.75]])
    body = "".join(f"{x} {y} {z} -1024 120 130 140\n" for x, y, z in pts)
    (tmp_path / "scan.pts").write_text(f"2\n{body}")
    np.testing.assert_array_equal(read_points(tmp_path / "scan.pts"), pts)
    (tmp_path / "short.pts").write_text(f"3\n{body}")
    with pytest.raises(ConfigError, match="first line says 3 points, the file holds 2"):
        read_points(tmp_path / "short.pts")
    (tmp_path / "plain.pts").write_text(body)  # no count line: read as .xyz
    np.testing.assert_array_equal(read_points(tmp_path / "plain.pts"), pts)


def test_las_survey_scan(tmp_path):
    # a LAS file as a survey delivers it, at UTM offsets: read to the millimetre, as float64
    laspy = pytest.importorskip("laspy", reason="laspy not installed (hrstereo[scans])")
    pts = np.array([[412345.678, 5432109.876, 210.5], [412346.001, 5432110.002, 211.25]])
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales, header.offsets = [0.001] * 3, [412000, 5432000, 0]
    las = laspy.LasData(header)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    las.write(tmp_path / "scan.las")
    got = read_points(tmp_path / "scan.las")
    assert got.dtype == np.float64 and np.abs(got - pts).max() < 1e-6
    (tmp_path / "bad.las").write_bytes(b"not a las file" * 20)
    with pytest.raises(ConfigError, match="bad.las: not a readable LAS/LAZ file"):
        read_points(tmp_path / "bad.las")


@pytest.mark.parametrize("module,name,extra", [("laspy", "scan.las", "scans"),
                                               ("pye57", "scan.e57", "e57")])
def test_a_scan_without_its_extra_names_the_extra(tmp_path, monkeypatch, module, name, extra):
    import sys
    monkeypatch.setitem(sys.modules, module, None)
    (tmp_path / name).write_bytes(b"x")
    with pytest.raises(ConfigError, match=rf"pip install 'hrstereo\[{extra}\]'"):
        read_points(tmp_path / name)


def test_e57_scans_are_read_in_the_files_frame(tmp_path):
    # two scans as a terrestrial scanner writes them, each with its own pose: the second turned
    # 90 degrees about z and moved to UTM-sized coordinates; both come back in the file's frame
    pye57 = pytest.importorskip("pye57", reason="pye57 not installed (hrstereo[e57])")
    a = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    b = np.array([[1.0, 0.0, 0.5], [0.0, 2.0, 1.5], [3.0, 1.0, 2.5]])
    t = np.array([412345.678, 5432109.876, 210.5])
    e57 = pye57.E57(str(tmp_path / "scan.e57"), mode="w")
    for pts, rot, tr in ((a, None, None), (b, np.array([np.sqrt(0.5), 0, 0, np.sqrt(0.5)]), t)):
        data = {f"cartesian{k}": pts[:, i].copy() for i, k in enumerate("XYZ")}
        e57.write_scan_raw(data, rotation=rot, translation=tr)
    e57.close()
    got = read_points(tmp_path / "scan.e57")
    turned = np.stack([-b[:, 1], b[:, 0], b[:, 2]], 1) + t  # x -> y, y -> -x
    assert got.dtype == np.float64 and got.shape == (5, 3)
    np.testing.assert_allclose(got, np.vstack([a, turned]), atol=1e-6)
    (tmp_path / "bad.e57").write_bytes(b"not an e57 file" * 100)
    with pytest.raises(ConfigError, match="bad.e57: not a readable E57 file") as e:
        read_points(tmp_path / "bad.e57")
    assert "\n" not in str(e.value)  # one line, not libE57Format's whole report
