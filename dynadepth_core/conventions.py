"""Frames, units and clocks used everywhere in dynadepth_core (DESIGN.md section 4).

Frames
    ``w``    world / odom: gravity-aligned, ENU-like, z up. ``g_w = [0, 0, +9.80665]`` points *up*.
    ``b``    IMU body frame (ROS ``imu_link``).
    ``c``    camera optical frame: x right, y down, z forward (REP 103 optical convention).
    ``c_k``  the camera at frame k; ``b_k`` the IMU body at frame k.
    ROS frame ids: ``odom``, ``base_link``, ``imu_link``, ``camera_optical_frame`` (parameters).

Naming
    ``T_ab`` is a 4x4 homogeneous transform with ``x_a = T_ab @ x_b`` (``R_ab``, ``p_ab`` its
    rotation and translation). ``T_cb`` maps IMU-frame points into the camera frame;
    ``T_ck_ck1`` maps points of frame k+1 into frame k (the motion of the camera from k to k+1
    expressed in c_k).

Units
    SI only: m, s, rad, m/s, m/s^2. Depth is metric (no "virtual baseline" factor).
    Gyro rad/s, accelerometer m/s^2 *specific force*: ``a_m = R_bw (a_w + g_w) + b_a + n_a``,
    so a resting IMU reads about +9.81 on its up axis. Noise densities are continuous-time:
    gyro rad/s/sqrt(Hz), accel m/s^2/sqrt(Hz), bias random walks rad/s^2/sqrt(Hz) and
    m/s^3/sqrt(Hz).

Time
    Stamps are integer nanoseconds (ROS header stamp, the sensor clock) until a difference becomes
    ``dt`` in float64 seconds.

Tensors
    Batched first (``(B, ...)``); device and dtype follow the inputs. Geometry and filter code works
    in float64 and float32; networks run in float32/bf16.

Error-state order of the EKF (18): ``[dphi, dp, dv, dg, db_g, db_a]`` (3 each).
6-DoF pose covariances are ordered ``[rotation, translation]`` inside dynadepth_core; the ROS layer
reorders to REP 103 / ``geometry_msgs`` order ``[x, y, z, roll, pitch, yaw]`` when publishing.
"""

GRAVITY_M_S2 = 9.80665
