"""The project's exception tree (the CLI prints these as `Type: message`, exit 1).

    TwdroneError
    ├── ConfigError        a config value is missing, unknown, of the wrong type or out of range
    │                      (settings_loader.py reads, the sections' check() validate); also a
    │                      ValueError, as it always was, so `except ValueError` still catches it
    ├── LinkError          a MAVLink connection failed or says too little (no heartbeat, no telemetry)
    │   ├── LinkTimeout    nothing came within the named timeout
    │   └── SigningKeyError  the signing key file is missing, unreadable or not 64 hex characters
    │                      (link/signing.py)
    ├── VehicleRefused     the vehicle would not arm or switch mode (with its COMMAND_ACK result)
    ├── LogError           an MCAP log is unreadable or not a twdrone log
    │   └── IdentifyError  the log cannot be identified at all: too short, no usable cycles
    │                      (tools/identify.py)
    ├── LiveError          the live view cannot start: foxglove-sdk missing, a bad HOST:PORT, the
    │                      port in use (evidence/live.py)
    ├── SitlError          `twdrone sim`'s SITL child did not start or exited early (with its log's tail)
    └── GuideRefused       the scenario's goal has no path (planner/guide.py: none within
                           planner.guide_range, start or goal enclosed, the goal inside an
                           obstacle): the run refuses to arm
ConfigError is importable from settings.py and settings_loader.py as well (where it was defined).
"""


class TwdroneError(Exception):
    """Base of every error the CLI reports without a traceback."""


class ConfigError(TwdroneError, ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range.

    Under TwdroneError with every other error the CLI reports; still a ValueError, which it has
    been since the first config: callers' `except ValueError` (and `pytest.raises(ValueError)`)
    keep catching it."""


class LinkError(TwdroneError):
    pass


class LinkTimeout(LinkError):
    pass


class VehicleRefused(TwdroneError):
    pass


class LogError(TwdroneError):
    pass


class SitlError(TwdroneError):
    """The bundled SITL (`twdrone sim`'s child process) did not start or exited early."""


class GuideRefused(TwdroneError):
    """The guide found no path to the scenario's goal: the run does not start (nothing is sent)."""


class PathError(TwdroneError):
    """A path on the command line cannot be used for what it is for (an output folder that is a
    file or cannot be created, an output file in a folder that cannot be written)."""
