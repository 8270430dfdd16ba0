"""Rerun recordings of plans (``plan.rrd``) and flights (``flight.rrd``), and reading them back.

Writing
-------
Each recording is its own explicit :class:`rerun.RecordingStream` (application id
``isac-mission``, a fresh recording id) with a file sink; the global recording is never touched,
so several recordings can be written in one process. ``log_time`` is disabled: the only
timelines are ours.

:func:`record_plan` (timeline ``slot``, sequence 0..N-1; ``iteration`` for the solver)

==========================================  =============================================================
entity                                      content
==========================================  =============================================================
``world``                                   static ViewCoordinates RIGHT_HAND_Z_UP (x east, y north, z up, m)
``world/users``                             static Points3D at z = 0, labels ``user k``
``world/sensing_points``                    static Points3D at z = 0, labels ``m j``
``world/sensing_area``                      static LineStrips3D, the red rectangle (if the scenario has one)
``world/uav/trajectory``                    static LineStrips3D, planned path at altitude H
``world/uav/endpoints``                     static Points3D, start and end at H
``world/uav/planned``                       Points3D per slot (q[n], H)
``world/links``                             LineStrips3D per slot, UAV -> each user labelled with its rate
``world/beampattern``                       ground heat map: static Mesh3D geometry (grid at z = -0.5 m) +
                                            per-slot ``vertex_colors`` (viridis over [max - 40 dB, max]);
                                            per-slot AnyValues ``gain_db`` (float32, row-major (ny, nx),
                                            row i = ``grid_y_m[i]``) and static AnyValues ``grid_x_m``,
                                            ``grid_y_m``, ``color_range_db``
``rates/user_{k}``                          Scalars per slot [bps/Hz]
``rates/sum``                               Scalars per slot, sum_k alpha_k r_k [bps/Hz]
``beampattern/point_{j}/gain_db``           Scalars per slot, 10 log10 a^H G a
``beampattern/point_{j}/threshold_db``      Scalars per slot, 10 log10 Gamma d^2; **not logged** where the
                                            threshold is 0 (comm-only, Gamma = 0): no constraint, no series
``power/total_w``                           Scalars per slot, transmit power [W]
``solver/objective``                        Scalars on timeline ``iteration`` (history[i] at i = 0, 1, ...)
``scenario``                                static TextDocument: the TOML text if given, else JSON
``summary``                                 static TextDocument: JSON ``{"kind": "plan", design, mode, ...}``
==========================================  =============================================================

:class:`FlightRecorder` (timeline ``flight_time``, a duration = the telemetry ``time_s``):
static ``world/users``, ``world/sensing_points``, ``world/sensing_area``, ``world/uav/trajectory``,
``world/beampattern`` geometry; per telemetry sample ``world/uav/flown`` (Points3D),
``world/uav/trail`` (growing LineStrips3D), ``world/uav/vehicle`` (Transform3D with the attitude,
child ``body`` = static FLU axes arrows), ``world/uav/planned`` (the planned position at that time),
``mission/current_item``, ``mission/slot``, ``tracking/error_m``, ``telemetry/ground_speed_mps``,
``rates/user_{k}``, ``rates/sum``, ``beampattern/point_{j}/gain_db``, ``threshold_db``;
``world/beampattern`` colours + ``gain_db`` whenever the slot changes; ``mission/item_reached``
(Scalars, the seq) and ``mission/events`` (TextLog) from :meth:`FlightRecorder.log_item_reached`;
after the flight, a simulator's ground truth from the flight's ``.tlog`` (sitl-mock's DEBUG_VECT
``TRUE_NED``): ``world/uav/true_position`` and ``tracking/true_error_m``
(:meth:`FlightRecorder.log_truth_from_tlog`); every other entity is the vehicle's estimate.

Flight evaluation: the *plan clock* starts at the mission start: the first sample within
``start_radius_m`` (horizontal) of q[0] and within ``max(2 m, 0.05 H)`` of the altitude H, unless
set with ``mission_start_s=``, by reaching mission item ``start_item_seq=`` (the waypoint at q[0],
reported through :meth:`FlightRecorder.log_item_reached`) or with
:meth:`FlightRecorder.mark_mission_start`; whichever comes first wins, except that with
``start_item_seq`` the proximity rule is off (the vehicle passes near q[0] while still climbing,
a fraction of a second before the autopilot reports the waypoint). The slot used at plan
time t is the slot whose planned instant n * slot_s is nearest, ``clip(floor(t / slot_s + 1/2), 0,
N - 1)`` (slot 0 before the start); its *planned* beams w[n], R_s[n] are evaluated with
:mod:`channel` at the flown horizontal position and the flown altitude (``rel_alt_m``, at least
1 m; ``use_flown_altitude=False`` uses H). The planned position at time t is q linearly
interpolated between the instants n * slot_s (q[0] before the start, q[N-1] after the end); the
tracking error is the horizontal distance to it.

Reading
-------
:func:`read_rrd` loads a file with rerun's own reader (``rerun.chunk.RrdReader``) into a
:class:`RecordingData` (entities, timelines, scalar series, any component); :func:`summarize`
and :func:`review_text` build the ``isac-mission review`` text from it.
"""

from .common import (APPLICATION_ID, FLIGHT_TIMELINE, ITERATION_TIMELINE, PLAN_TIMELINE,
                     TelemetryLike, evaluate_at)
from .flight import FlightPoint, FlightRecorder, attitude_quaternion_xyzw
from .plan import record_plan
from .read import RecordingData, Series, check_rrd, open_viewer, read_rrd, review_text, summarize
