"""The FDI dialect: generated at run time into a cache we own, decodable by a ground station."""

from __future__ import annotations

import math
import multiprocessing
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from fdi_service.mavlink import dialect


def _status(fdi, **overrides):
    fields = dict(
        time_boot_ms=1234,
        step=321,
        state=fdi.FDI_STATE_SENSOR_FAULT,
        active_filter=fdi.FDI_FILTER_RKF,
        fault_class=fdi.FDI_FAULT_CLASS_SENSOR,
        channel=fdi.FDI_CHANNEL_THETA,
        channel_name=b"theta",
        nqi=42.5,
        nqi_threshold=16.92,
        test_statistic=412.0,
        test_threshold=101.3,
        eps_rkf=0.0503,
        eps_akf=7.7804,
        confidence=0.93,
        scale_factors=[1.0, 1.0, 1.0, 25.0, 1.0, 1.0, 1.0, 1.0, 1.0],
        fading_factors=[1.0 + i / 10 for i in range(9)],
        missing_mask=0b100000000,
        rejected=0,
    )
    fields.update(overrides)
    return fdi.MAVLink_fdi_status_message(**fields)


def test_generates_into_the_given_cache_not_site_packages(tmp_path):
    import pymavlink

    before = sorted(
        p.name for p in (Path(pymavlink.__file__).parent / "dialects" / "v20").iterdir()
    )
    fdi = dialect.load(tmp_path)
    after = sorted(p.name for p in (Path(pymavlink.__file__).parent / "dialects" / "v20").iterdir())
    assert before == after
    generated = list(tmp_path.glob("dialect-*/fdi.py"))
    assert len(generated) == 1
    # one import per dialect content: an earlier load from another cache may serve it
    assert Path(fdi.__file__).parent.name == generated[0].parent.name
    assert Path(fdi.__file__).read_bytes() == generated[0].read_bytes()
    assert fdi.MAVLINK_MSG_ID_FDI_STATUS == dialect.FDI_STATUS_ID
    assert 52100 <= fdi.MAVLINK_MSG_ID_FDI_STATUS <= 59999
    # ardupilotmega is included, so AOA_SSA (11020) decodes with the same parser
    assert fdi.MAVLINK_MSG_ID_AOA_SSA == 11020
    # no temporary build folders left behind
    assert [p.name for p in tmp_path.iterdir()] == [generated[0].parent.name]


def test_second_load_reuses_the_cache(tmp_path):
    first = dialect.load(tmp_path)
    stamp = next(tmp_path.glob("dialect-*/fdi.py")).stat().st_mtime_ns
    assert dialect.load(tmp_path) is first
    assert next(tmp_path.glob("dialect-*/fdi.py")).stat().st_mtime_ns == stamp


def test_edited_xml_gets_its_own_cache_entry(tmp_path):
    original = dialect.xml_path().read_text()
    edited = tmp_path / "fdi.xml"
    edited.write_text(original.replace("Time since the monitor started.", "Edited."))
    dialect.load(tmp_path / "cache")
    dialect.load(tmp_path / "cache", xml=edited)
    assert len(list((tmp_path / "cache").glob("dialect-*"))) == 2


def test_invalid_xml_is_refused_with_a_reason(tmp_path):
    bad = tmp_path / "fdi.xml"
    bad.write_text(
        dialect.xml_path()
        .read_text()
        .replace('type="float" name="nqi"', 'type="floaty" name="nqi"')
    )
    with pytest.raises(dialect.DialectError, match="mavgen"):
        dialect.load(tmp_path / "cache", xml=bad)
    assert not list((tmp_path / "cache").glob("dialect-*/fdi.py"))


def _load_in_child(cache: str) -> str:
    return dialect.load(cache).__file__


def test_two_processes_generating_at_once_agree(tmp_path):
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(2) as pool:
        paths = pool.map(_load_in_child, [str(tmp_path)] * 2)
    assert paths[0] == paths[1]
    assert len(list(tmp_path.glob("dialect-*"))) == 1
    assert not list(tmp_path.glob(".build-*"))
    # the winner's module is complete and importable here too
    assert dialect.load(tmp_path).MAVLINK_MSG_ID_FDI_STATUS == 52100


def test_fdi_status_round_trips(tmp_path):
    fdi = dialect.load(tmp_path)
    sender = fdi.MAVLink(None, srcSystem=1, srcComponent=191)
    data = _status(fdi, eps_akf=math.nan).pack(sender)
    receiver = fdi.MAVLink(None)
    (msg,) = receiver.parse_buffer(data)
    assert msg.get_type() == "FDI_STATUS"
    assert msg.state == fdi.FDI_STATE_SENSOR_FAULT
    assert msg.channel == fdi.FDI_CHANNEL_THETA and msg.channel_name == "theta"
    assert msg.nqi == pytest.approx(42.5)
    assert msg.scale_factors[3] == pytest.approx(25.0)
    assert msg.fading_factors[8] == pytest.approx(1.8)
    assert math.isnan(msg.eps_akf)
    assert msg.missing_mask == 256


def test_a_ground_station_with_only_the_xml_decodes_fdi_status(tmp_path):
    """Independent generation with pymavlink's mavgen.py tool, in another process."""
    fdi = dialect.load(tmp_path / "ours")
    frame = bytes(_status(fdi).pack(fdi.MAVLink(None, srcSystem=1, srcComponent=191)))
    gcs = tmp_path / "gcs"
    gcs.mkdir()
    for xml in dialect._include_tree(dialect.xml_path(), dialect.pymavlink_definitions()):
        source = dialect.xml_path() if xml == "fdi.xml" else dialect.pymavlink_definitions() / xml
        (gcs / xml).write_bytes(source.read_bytes())
    mavgen = Path(sys.executable).parent / "mavgen.py"
    subprocess.run(
        [
            sys.executable,
            str(mavgen),
            "--lang=Python3",
            "--wire-protocol=2.0",
            f"--output={gcs / 'gcsfdi'}",
            str(gcs / "fdi.xml"),
        ],
        check=True,
        capture_output=True,
        timeout=60,
    )
    script = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {str(gcs)!r})
        import gcsfdi
        m = gcsfdi.MAVLink(None).parse_buffer(bytes.fromhex({frame.hex()!r}))[0]
        print(m.get_type(), m.step, m.channel_name, round(m.eps_rkf, 4),
              round(m.scale_factors[3], 1))
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", script], check=True, capture_output=True, text=True, timeout=60
    )
    assert out.stdout.split() == ["FDI_STATUS", "321", "theta", "0.0503", "25.0"]
