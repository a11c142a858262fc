import pytest

from twdrone_mav.settings import load_config


@pytest.fixture(scope="session")
def cfg():
    return load_config()
