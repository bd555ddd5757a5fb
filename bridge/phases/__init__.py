"""The commander's phases, in order: connect -> prepare -> follow -> safe landing -> land.

Each is a small unit on a shared :class:`bridge.runtime.Runtime`; only connect opens
sockets, the others read telemetry and send setpoints through the session's plugins, so
a test can drive them with fake sessions.
"""
