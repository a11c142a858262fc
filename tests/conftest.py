import pytest

from twdrone_mav.settings import load_config


@pytest.fixture(scope="session")
def cfg():
    return load_config()


@pytest.fixture(autouse=True)
def _own_state_dir(tmp_path_factory, monkeypatch):
    """Each test its own state folder (control/param_journal.py): a record of autopilot changes
    one test leaves (a killed companion) must not be restored by another's run."""
    monkeypatch.setenv("TWDRONE_STATE_DIR", str(tmp_path_factory.mktemp("state")))
