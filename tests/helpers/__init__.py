"""Helpers the tests share: in-process loops on a fake clock, MAVLink peers, ports, polling."""
