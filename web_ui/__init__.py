"""The browser teleoperation page (viser), a client of the control loop: see docs/ui.md.

``web_ui.app.start_ui(loop, config)`` serves it and returns a handle with ``.port`` and
``.close()``.
"""
