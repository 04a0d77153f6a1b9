"""ament_pep257 over the package, the ament_python template's test with the project's additions."""
import configparser
from pathlib import Path

import pytest
from ament_pep257.main import main

REPO = Path(__file__).resolve().parents[1]


def _config():
    """The docstring codes and the excluded files (none now), from .flake8 (one statement of the style)."""
    cfg = configparser.ConfigParser()
    cfg.read(REPO / ".flake8")
    ignore = cfg.get("pep257", "add-ignore").split(",")
    excludes = [str(REPO / f.strip().rstrip(","))
                for f in cfg.get("flake8", "exclude", fallback="").split() if f.strip()]
    return ignore, excludes


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257(monkeypatch):
    monkeypatch.chdir(REPO)
    ignore, excludes = _config()
    rc = main(argv=[str(REPO), str(REPO / "test"), "--add-ignore", *ignore,
                    *(["--exclude", *excludes] if excludes else [])])
    assert rc == 0, "Found code style errors / warnings"
