"""The line protocol's pure functions, fed recorded and malformed lines (no I/O)."""
import pytest

from hrstereo.trigger import protocol as pr


class TestChecksum:
    @pytest.mark.parametrize("line", [
        # NMEA 0183 sentences with their published checksums: an independent reference
        b"$GPRMC,081836,A,3751.65,S,14507.36,E,000.0,360.0,130998,011.3,E*62",
        b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47",
    ])
    def test_published_nmea_checksums_decode(self, line):
        assert pr.decode(line + b"\r\n")[0] in ("GPRMC", "GPGGA")

    def test_encode_decode_round_trip(self):
        line = pr.encode("P", 4294967295, 18446744073709551615)
        assert line.endswith(b"\r\n") and len(line) <= pr.MAX_LINE
        assert pr.decode(line) == ["P", "4294967295", "18446744073709551615"]

    def test_lower_case_checksum_and_bare_newline_accepted(self):
        line = pr.encode("PONG", "7", 12).decode().lower().replace("pong", "PONG")
        assert pr.decode(line.rstrip("\r\n").encode() + b"\n") == ["PONG", "7", "12"]


class TestDecodeErrors:
    @pytest.mark.parametrize("line, reason", [
        (b"P,1,2*00", "start"),
        (b"$P,1,2", "end in"),
        (b"$P,1,2*4", "end in"),
        (b"$P,1,2*ZZ", "hex"),
        (b"$P,1,3*" + b"%02X" % pr.checksum(b"P,1,2"), "checksum"),
        (b"$P,1,\x002*00", "non-printable"),
        (b"$P," + b"1" * 90 + b"*00", "too long"),
    ])
    def test_error_malformed_line(self, line, reason):
        with pytest.raises(pr.ProtocolError, match=reason):
            pr.decode(line)

    @pytest.mark.parametrize("field", ["a,b", "a*", "$", "\t", "é"])
    def test_error_encode_reserved_character(self, field):
        with pytest.raises(ValueError, match="reserved or non-printable"):
            pr.encode("ERR", field)

    def test_error_encode_too_long(self):
        with pytest.raises(ValueError, match="exceeds"):
            pr.encode("ERR", "x" * 80)


class TestParseReport:
    @pytest.mark.parametrize("fields, expected", [
        (["P", "3", "1000"], pr.Pulse(3, 1000)),
        (["PONG", "12", "77"], pr.Pong("12", 77)),
        (["OK", "RATE", "10.000"], pr.Ok("RATE", ("10.000",))),
        (["OK", "START"], pr.Ok("START", ())),
        (["ERR", "RATE", "ARG", "too fast"], pr.Err("RATE", "ARG", "too fast")),
        (["VER", "fw 2.1", "1"], pr.Version("fw 2.1", 1)),
    ])
    def test_messages(self, fields, expected):
        assert pr.parse_report(fields) == expected

    @pytest.mark.parametrize("fields", [
        ["Q", "1"], ["P", "1"], ["P", "-1", "5"], ["P", "4294967296", "5"], ["P", "1", "x"],
        ["PONG", "", "5"], ["OK"], ["ERR", "RATE"], ["VER", "fw"], ["VER", "fw", "one"], ["VER"],
    ])
    def test_error_bad_fields(self, fields):
        with pytest.raises(pr.ProtocolError):
            pr.parse_report(fields)


class TestLineSplitter:
    def test_lines_split_across_reads(self):
        s = pr.LineSplitter()
        assert s.feed(b"$P,1,2*") == []
        assert s.feed(b"00\r\n$P,2") == [b"$P,1,2*00"]
        assert s.feed(b",3*00\n\n") == [b"$P,2,3*00", b""]

    def test_overlong_run_reported_once_then_recovers(self):
        s = pr.LineSplitter()
        first = s.feed(b"\xff" * 50)
        second = s.feed(b"\xff" * 50)
        assert first == [] and len(second) == 1 and len(second[0]) == pr.MAX_LINE
        assert s.feed(b"\xff" * 500) == []
        assert s.feed(b"junk\n$P,1,2*00\n") == [b"$P,1,2*00"]

    def test_reset_drops_partial_line(self):
        s = pr.LineSplitter()
        s.feed(b"$P,1")
        s.reset()
        assert s.feed(b",2*00\n") == [b",2*00"]
