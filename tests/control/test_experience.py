import json

import numpy as np
import pytest

from control.kinematics import ARM_JOINT_NAMES
from control.via_library import (
    EXPERIENCE_FILE,
    ExperienceError,
    load_experience,
    save_experience,
    shipped_experience,
)


def test_shipped_experience_is_valid_and_within_joint_limits(kin):
    chains = shipped_experience()
    assert EXPERIENCE_FILE.is_file() and chains
    for chain in chains:
        for d in chain:
            assert d.shape == (3 + len(ARM_JOINT_NAMES),)
            assert np.all(d[3:] >= kin.lower[3:] - 1e-6) and np.all(d[3:] <= kin.upper[3:] + 1e-6)
    prov = json.loads(EXPERIENCE_FILE.read_text())["provenance"]
    assert prov["command"].startswith("python -m control.experience") and prov["chains_kept"] == len(chains)


def test_round_trip(tmp_path):
    chain = [np.concatenate([[1.0, 2.0, 0.5], np.linspace(0.1, 0.8, 8)])]
    save_experience([chain], tmp_path / "e.json", {"test": True})
    back = load_experience(tmp_path / "e.json")
    np.testing.assert_allclose(back[0][0][3:], chain[0][3:], atol=1e-5)
    assert np.all(back[0][0][:3] == 0)  # the base is the goal's, put in at use


@pytest.mark.parametrize("content,needle", [
    ("not json", "not JSON"),
    (json.dumps({"format": "other"}), "not a via-experience file"),
    (json.dumps({"format": "teleop-intent/via-experience/1", "joint_names": ["a"], "chains": []}), "joint_names"),
    (json.dumps({"format": "teleop-intent/via-experience/1", "joint_names": list(ARM_JOINT_NAMES),
                 "chains": [[[0.1] * 7]]}), "finite numbers"),
    (json.dumps({"format": "teleop-intent/via-experience/1", "joint_names": list(ARM_JOINT_NAMES),
                 "chains": [[[0.1] * 7 + [float("nan")]]]}).replace("NaN", "NaN"), "finite numbers"),
    (json.dumps({"format": "teleop-intent/via-experience/1", "joint_names": list(ARM_JOINT_NAMES),
                 "chains": [[]]}), "1-16 configurations"),
])
def test_bad_files_are_clear_errors(tmp_path, content, needle):
    f = tmp_path / "bad.json"
    f.write_text(content)
    with pytest.raises(ExperienceError, match=needle):
        load_experience(f)
    with pytest.raises(ExperienceError, match="cannot read"):
        load_experience(tmp_path / "missing.json")
