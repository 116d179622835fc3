"""Haptics bridge: a haptic device (sim, replay, OpenHaptics) published over Zenoh.

Run with ``python -m haptics_bridge``; the wire format is in :mod:`server.protocol`.
"""
