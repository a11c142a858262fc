"""twdrone-mav: MPPI ground/flight planning for two-wheeled drones as a MAVLink companion controller."""
__version__ = "0.1.0"
