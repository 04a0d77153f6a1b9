"""ament_flake8 over the package, the ament_python template's test with the project's config."""
from pathlib import Path

import pytest
from ament_flake8.main import main_with_errors

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8(monkeypatch):
    monkeypatch.chdir(REPO)   # ament_flake8 skips the dot and underscore folders under the working directory
    rc, errors = main_with_errors(argv=["--config", str(REPO / ".flake8"), str(REPO)])
    assert rc == 0, "Found %d code style errors / warnings:\n" % len(errors) + "\n".join(errors)
