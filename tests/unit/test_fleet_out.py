"""The fleet's output folder is checked before any log is replayed: made if absent, refused with
the reason where it cannot take the tables."""

from __future__ import annotations

import pytest

from fdi_service.fleet.discover import FleetError
from fdi_service.fleet.runner import writable_folder


def test_the_out_folder_is_made_or_refused_with_why(tmp_path):
    writable_folder(tmp_path / "a" / "b")  # made, parents too
    assert (tmp_path / "a" / "b").is_dir() and not any((tmp_path / "a" / "b").iterdir())
    (tmp_path / "file").write_text("x")
    with pytest.raises(FleetError, match="is a file, not a folder"):
        writable_folder(tmp_path / "file")
    with pytest.raises(FleetError, match="cannot write there"):
        writable_folder(tmp_path / "file" / "under")
