"""The registry of robot description formats (harness.model.robots.formats) against the contract's suffixes.

The schema (harness.contract.robot_file) decides which paths name a robot file; the registry decides how each
is read. A format in one and not the other is a file a scenario names that no reader takes, or a reader no
scenario can reach.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from harness.contract.errors import RobotError
from harness.contract.robot_file import DESCRIPTION_SUFFIXES, is_robot_path
from harness.model.robots import load_robot
from harness.model.robots.formats import FORMATS, format_of


def test_the_registrys_suffixes_are_the_contracts_each_of_one_format():
    registry = [s for fmt in FORMATS for s in fmt.suffixes]
    assert len(registry) == len(set(registry)), registry  # no suffix read two ways
    assert sorted(registry) == sorted(DESCRIPTION_SUFFIXES)
    assert len({fmt.name for fmt in FORMATS}) == len(FORMATS)
    for fmt in FORMATS:
        for suffix in fmt.suffixes:
            assert suffix.startswith(".") and suffix == suffix.lower()
            # a path the schema takes for a robot file, whatever its case, reaches this format's reader
            assert is_robot_path(f"arm{suffix.upper()}") and format_of(Path(f"dir/arm{suffix.upper()}")) is fmt


def test_a_file_of_no_format_is_refused_by_name(tmp_path):
    with pytest.raises(RobotError, match=r"arm\.sdf: not a robot description the harness reads; those end in ") as e:
        format_of(tmp_path / "arm.sdf")
    assert all(f"{s} ({fmt.name})" in str(e.value) for fmt in FORMATS for s in fmt.suffixes), e.value
    # a robot mapping whose file is another mapping: its suffix is the schema's, but no description's
    inner = tmp_path / "inner.yaml"
    inner.write_text("file: serial_3r\n")
    with pytest.raises(RobotError, match=r"inner\.yaml: not a robot description"):
        load_robot({"file": str(inner)})
