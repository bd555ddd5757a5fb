"""sim.sitl: the MAVLink 2 vehicle endpoint that makes a simulated vehicle behave like PX4 SITL.

Modules, one job each:

- ``cli``: ``flightvf-sim``, the process (arguments, READY/EXIT lines, signals);
- ``runtime``: the single-threaded loop (physics, links, pacing: N x real time, lockstep);
- ``link``: one UDP link (robust per-datagram decoding, encoders, peers);
- ``vehicle_endpoint``: the PX4 personality, routing messages to one module per concern
  (as MAVSDK's plugins): ``endpoint_core`` (shared state), ``arming``, ``flight_modes``,
  ``offboard``, ``failsafe``, ``commands``, ``streaming``, ``mission_flight``;
- ``ardupilot``: the ArduCopter personality on the same machinery;
- ``px4_modes``: custom_mode packing and base_mode flags;
- ``setpoints``: SET_POSITION_TARGET_LOCAL_NED with PX4's type_mask rules, NED -> ENU;
- ``telemetry``: snapshots in MAVLink units, message builders, stream scheduler;
- ``params`` + ``param_service``, ``mission``, ``ftp``, ``signing``: the parameter,
  mission, FTP and signing protocols; ``messages``: TIMESYNC/PROTOCOL_VERSION fields
  pymavlink lacks; ``tlog``: the vehicle's .tlog in vehicle time;
- ``obstacle_publisher``: obstacle points and poses from system 200.

User documentation and measured figures: docs/results/sitl.md.
"""
