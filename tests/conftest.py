import pytest

from twdrone_mav.params import load_config


@pytest.fixture(scope="session")
def cfg():
    return load_config()
