"""The recordings in bags/ replay to their recorded verdicts, through the installed command."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from eha_fdd.io.recordings import read_ground_truth, read_recording

BAGS = Path(__file__).resolve().parent.parent / "bags"
EXPECTED = json.loads((BAGS / "expected.json").read_text())
CLI = Path(sys.executable).with_name("eha-fdd")


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_replay_matches_expected_and_ground_truth(name):
    run = subprocess.run([str(CLI), "replay", str(BAGS / name), "--json"], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout) == EXPECTED[name]
    truth = read_ground_truth(BAGS / name)
    verdict = EXPECTED[name]
    assert verdict["jam"] == truth["jammed"]
    if truth["jammed"]:  # raised after the lock engaged and within a second of the motion demand
        assert truth["jam_stamp"] < verdict["jam_stamp"] < truth["motion_start_stamp"] + 1.0


def _metadata(name):
    return yaml.safe_load((BAGS / name / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_bags_are_written_as_rosbag2_writes_them(name):
    meta = _metadata(name)
    assert meta["version"] == 9 and meta["ros_distro"] == "jazzy"
    files = [BAGS / name / f for f in meta["relative_file_paths"]]
    assert all(f.is_file() and f.stat().st_size < 2 * 2**20 for f in files), files   # bags/ stays small
    if meta["storage_identifier"] == "mcap":   # compressed inside the file, chunk by chunk
        assert (meta["compression_mode"], meta["compression_format"]) == ("", "") and files[0].suffix == ".mcap"
    else:   # SQLite3 storage compresses nothing itself: rosbag2's file mode
        assert meta["storage_identifier"] == "sqlite3"
        assert (meta["compression_mode"], meta["compression_format"]) == ("file", "zstd")
    assert sorted(_metadata(n)["storage_identifier"] for n in EXPECTED) == ["mcap", "mcap", "mcap", "sqlite3"]


@pytest.mark.parametrize("name", sorted(n for n in EXPECTED if _metadata(n)["storage_identifier"] == "mcap"))
def test_mcap_bags_open_with_the_mcap_reader(name):
    """A reader other than rosbags (Foxglove's mcap, ros2 profile) decodes every message."""
    mcap_reader = pytest.importorskip("mcap.reader")
    from mcap_ros2.decoder import DecoderFactory

    meta = _metadata(name)
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    samples = read_recording(BAGS / name)
    with open(BAGS / name / meta["relative_file_paths"][0], "rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        assert {c.compression for c in reader.get_summary().chunk_indexes} == {"zstd"}
        seen, positions = dict.fromkeys(counts, 0), []
        for _, channel, _, decoded in reader.iter_decoded_messages():
            seen[channel.topic] += 1
            if channel.topic == "/eha/position":
                positions.append(decoded.position[0])
    assert seen == counts
    assert positions == samples.position_m.tolist()
