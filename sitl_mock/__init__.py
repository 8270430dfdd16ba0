"""Mock PX4-like autopilot speaking MAVLink 2 (shares no code with isac_mission).

``sitl-mock --connect udpin:127.0.0.1:14550`` (or ``python -m sitl_mock``) runs one quadrotor,
system id 1, component id 1, behind any pymavlink connection string.

Modules
    ``vehicle``        PX4-like navigator, mission executor, OFFBOARD and vehicle (pure, no sockets)
    ``control``        PX4's horizontal position/velocity loops (PositionControl)
    ``disturbance``    seeded wind, gusts and GPS error
    ``trajectory``     PX4's jerk-limited auto-mode trajectory (look-ahead, corner and braking laws)
    ``params``         PX4 parameter names, defaults, ranges and types
    ``mission_store``  vehicle side of the MAVLink mission protocol (pure state machine)
    ``telemetry``      telemetry messages built from the vehicle state
    ``link``           the pymavlink connection with seeded loss / duplication
    ``server``         command handling, timers and the main loop
    ``geo``            local ENU frame around home (pymap3d), ``px4`` PX4 custom modes

Time
    The simulation advances in fixed steps of ``--physics-step-s`` (0.02 s) of *simulated*
    time; the number of steps run is wall time elapsed x ``--speedup``.  Every timestamp the
    mock sends (``time_boot_ms``, ``time_usec``) is simulated time since start, so a client
    can rebuild the simulated timeline at any speed-up.

    Message *rates* are in wall-clock time, so that clients never time out and are never
    flooded whatever the speed-up:

    ============================================  =============================================
    HEARTBEAT, SYS_STATUS, MISSION_CURRENT        1 Hz (plus HEARTBEAT on every mode/arm change,
                                                  MISSION_CURRENT whenever the current item
                                                  changes)
    GLOBAL_POSITION_INT, LOCAL_POSITION_NED,      10 Hz x min(speedup, 5): 10 Hz at real time,
    ATTITUDE                                      50 Hz from speed-up 5 on
    GPS_RAW_INT 5 Hz, VFR_HUD 4 Hz,
    EXTENDED_SYS_STATE 2 Hz (and on takeoff and
    landing), HOME_POSITION 0.5 Hz
    MISSION_ITEM_REACHED                          once per item, preceded by a GLOBAL_POSITION_INT
                                                  stamped with the exact simulated time and
                                                  position of the arrival
    ============================================  =============================================

    SET_MESSAGE_INTERVAL sets a stream's wall-clock interval (0 = default, -1 = off).

Link
    The one-line ``sitl-mock: <connection> home=...`` on stderr is printed once the link is
    open (a launcher can wait for it).  With ``udpin:`` every client heard in the last 15 s gets
    the traffic, so e.g. MAVProxy and a ground station can share the mock.  Messages addressed
    to another system/component (target ids other than 0 or 1) are ignored, as are malformed
    bytes and unknown messages (logged at debug level with ``-v``).

Commands (COMMAND_LONG and COMMAND_INT, each answered with COMMAND_ACK)
    REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION,
    COMPONENT_ARM_DISARM (21196 forces), DO_SET_MODE (PX4 custom modes), MISSION_START,
    NAV_TAKEOFF (COMMAND_LONG param7 is AMSL, as PX4), NAV_LAND, NAV_RETURN_TO_LAUNCH,
    DO_CHANGE_SPEED, DO_SET_MISSION_CURRENT; anything else is MAV_RESULT_UNSUPPORTED.
    Starting a mission (DO_SET_MODE AUTO.MISSION or MISSION_START) is DENIED when disarmed or
    when there is no mission; while the mission runs it is ACCEPTED without restarting.
    Also served: SET_MODE, MISSION_SET_CURRENT, PING, TIMESYNC, SET_POSITION_TARGET_LOCAL_NED
    (OFFBOARD; LOCAL_NED, or BODY_NED for velocity/acceleration; the type_mask's ignored fields
    are not controlled; FORCE_SET is ignored).  DO_SET_MODE OFFBOARD without a recent stream is
    TEMPORARILY_REJECTED, as PX4's commander answers.

Disturbances and ground truth
    Steady wind (PX4 SIH's SIH_WIND_N/E), gusts, GPS error of the estimate: see
    :mod:`sitl_mock.disturbance`.  Every position message reports the estimate; the truth is
    the mock-only DEBUG_VECT ``TRUE_NED`` (x north, y east, z down, m from home, simulated
    time_usec), streamed with the fast streams.

Parameters
    PX4's parameter protocol over :mod:`sitl_mock.params` (PX4 names, defaults, ranges, types):
    PARAM_REQUEST_LIST, PARAM_REQUEST_READ by name or index, PARAM_SET, each answered with
    PARAM_VALUE (INT32 values bytewise, as PX4).  A PARAM_SET PX4 would refuse (unknown name,
    NaN/inf, outside the range) changes nothing and is answered with a STATUSTEXT naming the
    parameter and the reason (and the unchanged PARAM_VALUE for a known name).

Flight timing semantics (what a planner can rely on) are described in :mod:`sitl_mock.vehicle`:
PX4's jerk-limited trajectory with the 3-point look-ahead, so every waypoint is approached as if
the vehicle had to stop at the one after it; waypoints are reached at their acceptance radius,
holds count from there and MISSION_ITEM_REACHED comes after the hold.
"""

__all__ = ["__version__"]
__version__ = "0.1.0"
