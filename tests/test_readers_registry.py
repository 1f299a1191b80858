"""read_tracks: format detection from content, folders, sorting, missing/unknown inputs."""

import numpy as np
import pytest

from trajpool.data.readers import READERS, detect_format, read_tracks
from trajpool.data.readers.ngsim_text import NGSIM_COLUMNS
from trajpool.data.writers import write_ngsim_text
from trajpool.errors import InputError


def _cols(vehicles, frames):
    veh = np.repeat(vehicles, len(frames))
    fr = np.tile(frames, len(vehicles))
    cols = {c: np.zeros(len(veh)) for c in NGSIM_COLUMNS}
    cols.update(Vehicle_ID=veh, Frame_ID=fr, Local_X=np.full(len(veh), 6.0), Local_Y=fr * 4.0,
                v_Length=np.full(len(veh), 15.0), v_Width=np.full(len(veh), 6.0), Lane_ID=np.ones(len(veh)))
    return cols


def test_registered_readers():
    for name in ("ngsim_text", "ngsim_csv", "deo_mat", "highd"):
        assert name in READERS and READERS.get(name).name == name
    assert set(READERS.names()) >= {"deo_mat", "highd", "ngsim_csv", "ngsim_text"}  # registered in one place


@pytest.mark.parametrize("name", READERS.names())
def test_every_reader_sniffs_junk_out_and_refuses_it_by_name(name, tmp_path):
    """What a new reader gets for free: its registered name is its own, it does not claim an empty or a
    junk file, and reading one is an InputError that names the file (never a traceback)."""
    reader = READERS.get(name)
    assert reader.name == name
    empty, junk = tmp_path / "empty.txt", tmp_path / "junk.csv"
    empty.write_bytes(b"")
    junk.write_text("this is not, trajectory data\n1,2\n")
    assert not reader.sniff(empty) and not reader.sniff(junk)
    for path in (empty, junk):
        with pytest.raises(InputError) as e:
            read_tracks(path, fmt=name)
        assert path.name in str(e.value)


def test_missing_file_and_unknown_format(tmp_path):
    with pytest.raises(InputError, match="not found") as e:
        read_tracks(tmp_path / "nope.txt")
    assert "nope.txt" in str(e.value)
    junk = tmp_path / "junk.txt"
    junk.write_text("this is not trajectory data\n")
    with pytest.raises(InputError, match="unknown file format; known formats: .*ngsim_text") as e:
        read_tracks(junk)
    assert "junk.txt" in str(e.value)
    with pytest.raises(InputError, match="unknown format 'xml'"):
        read_tracks(junk, fmt="xml")
    with pytest.raises(InputError, match="no readable files"):
        (tmp_path / "empty").mkdir()
        read_tracks(tmp_path / "empty")


def test_folder_and_files_concatenate_sorted(tmp_path):
    # rows deliberately out of order inside a file
    c = _cols(np.array([5, 2]), np.array([3, 1, 2]))
    write_ngsim_text(tmp_path / "us101-0750-0805.txt", c)
    write_ngsim_text(tmp_path / "i80-1600-1615.txt", _cols(np.array([1]), np.array([1, 2])))
    t = read_tracks(tmp_path)
    assert [r.name for r in t.recordings] == ["i80-1600-1615", "us101-0750-0805"]
    assert len(t) == 8
    keys = np.stack([t.recording, t.vehicle, t.frame], axis=1).tolist()
    assert keys == sorted(keys)
    assert t.vehicle[t.recording == 1].tolist() == [2, 2, 2, 5, 5, 5]
    assert detect_format(tmp_path / "i80-1600-1615.txt") == "ngsim_text"
    # the same two files given explicitly give the same table
    u = read_tracks([tmp_path / "i80-1600-1615.txt", tmp_path / "us101-0750-0805.txt"])
    np.testing.assert_array_equal(u.frame, t.frame)
