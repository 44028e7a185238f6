# GT-MAB as the paper flew it: every option of the system, one file for the ground station, the emulator
# and (its blimp/link/actuators/bridge sections) the bridge on the Pi. Reference: docs/configuration.md.
blimp: {id: '01', name: GT-MAB}
vehicle:
  m_rb: 0.1249
  inertia: [0.005821, 0.005821, 0.005821]
  added_mass: [0.0466, 0.0466, 0.0545]
  r_z_gb: 0.05
  r_z_tg: 0.245
  damping_linear: [0.0125, 0.0125, 0.048]
  damping_angular: [0.000862, 0.000862, 0.000862]
  gravity: 9.8
  net_weight_n: 0.0
actuators:
  newtons_per_gram: 0.0098
  horizontal:
    duty: [0.0, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
    thrust_g: [0.0, 0.33, 0.771, 1.43, 2.09, 2.75, 3.52, 4.52, 5.18, 6.06]
  vertical:
    duty: [-1.0, -0.8, -0.6, -0.4, -0.2, 0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    thrust_g: [-1.87, -1.43, -0.991, -0.551, -0.11, 0.0, 0.22, 1.1, 2.2, 3.3, 4.63]
  fan_spacing_m: 0.053
  channel_motors: [4, 1, 5, 6, 2, 3]
  throttle_steps: 250
  packet_id: null
controller:
  kind: fbl-cbf
  fbl:
    k1: [1.1, 1.1, 5.0, 0.4]
    k2: [0.5, 0.5, 5.0, 0.4]
  cbf:
    barrier: quadratic
    phi_limit_deg: 5.0
    theta_limit_deg: 5.0
    gamma_phi: 10.0
    gamma_theta: 10.0
    yaw: {enabled: false, limit_deg: 10.0, gamma: 10.0}
    actuator_limits: true
    qp: {eps_abs: 1.0e-08, eps_rel: 1.0e-08, max_iter: 4000, polish: true, slack_weight: 1000.0, actuator_margin: 1.0,
         least_distance: true,
         input_weights: [1.0, 1.0, 1.0, 100.0]}
  lqr:
    q_diag: [100, 100, 100, 0.01, 0.01, 0.04, 400, 400, 400, 32.83, 32.83, 32.83]
    r_diag: [81632.65, 81632.65, 2500, 100000000.0]
    discrete: true
  nmpc:
    weights:
      q: [100.0, 100.0, 100.0, 0.04, 400.0, 400.0, 400.0, 328.28]
      r: [8163.27, 8163.27, 250.0, 10000000.0]
    paper_box: [0.035, 0.035, 0.2, 0.001]
    state_limits: {phi_limit_deg: 5.0, theta_limit_deg: 5.0, slack_l1: 1000.0, slack_l2: 1000000.0}
    fallback: {max_shifted_ticks: 5, hold: lqr}
    ipopt: {horizon_steps: 10, step_s: 0.05, substeps: 1, input_bounds: paper_box, state_constraints: false,
            budget_fraction: 0.8, budget_s: null, max_iter: 100, tol: 1.0e-06, acceptable_tol: 0.0001, warm_start: true,
            hessian: gauss-newton, jit: false}
    rti: {horizon_steps: 10, step_s: 0.1, substeps: 1, state_constraints: true, budget_fraction: 0.5, budget_s: null,
          qp_solver: daqp, jit: false}
trajectories:
  line: {speed_mps: 0.05, duration_s: 40.0, settle_s: 20.0, cbf_gamma: null}
  helix: {radius_m: 0.75, period_s: 40.0, climb_m: 0.5, settle_s: 20.0, cbf_gamma: null}
  sawtooth: {side_m: 0.5, leg_s: 45.0, height_m: 0.5, settle_s: 0.0, cbf_gamma: 1.0}
  swap: {hold_s: 3.0, move_s: 40.0, settle_s: 15.0, distance_m: 1.5, cbf_gamma: null}
  swing: {hold_s: 3.0, step_m: 0.1, step_s: 2.0, ring_s: 8.0, settle_s: 2.0, cbf_gamma: null}
  sysid: {duration_s: 60.0, amplitude_m: 0.4, amplitude_z_m: 0.1, amplitude_yaw_deg: 20.0, accel_mps2: 0.15,
          min_frequency_hz: 0.05, max_frequency_hz: 0.4, ramp_s: 3.0, settle_s: 5.0, cbf_gamma: null}
  breakout: {speed_mps: 0.3, distance_m: 4.0, settle_s: 5.0, cbf_gamma: null}
loop: {rate_hz: 100.0, timer: timerfd}
safety:
  mocap_stale_s: 0.2
  tracking_lost_s: 1.0
  imu_stale_s: 1.0
  bridge_lost_s: 0.5
  max_roll_deg: 25.0
  max_pitch_deg: 25.0
  missed_deadline_streak: 10
  geofence:
    min_ned: [-3.0, -3.0, -3.0]
    max_ned: [3.0, 3.0, -0.1]
  landing_ramp_s: 1.0
  arm_hold_s: 1.0
  auto_arm: true
  arm_timeout_s: 15.0
estimator: {position_noise_m: 0.0005, acceleration_noise: 0.05, outlier_gate_m: 0.15, max_consecutive_outliers: 3,
  gyro_bias_gain: 0.2, imu_timeout_s: 0.1, rate_filter_hz: 3.0}
natnet:
  server_address: 127.0.0.1
  local_address: 127.0.0.1
  command_port: 1510
  data_port: 1511
  multicast_group: 239.255.42.99
  transport: multicast
  rigid_body: blimp
  version: null
  keepalive_s: 1.0
  echo_interval_s: 0.25
  frame:
    long_arm_heading_deg: 0.0
    origin_ned: [0.0, 0.0, 0.0]
    body_yaw_deg: 0.0
    up_axis: y            # Motive's streaming setting "Up Axis" (y or z); `groundstation doctor` warns on a mismatch
link:
  # Mutual TLS with the lab's keys: `groundstation pki init DIR` writes them and DIR/link.yaml, which fills in
  # link.tls (pass it after this file: --config config/gt-mab.yaml --config DIR/link.yaml). docs/security.md
  security: tls
  tls:
    ca: null
    certificate: null
    private_key: null
    command_secret: null
    verify_name: false
    close_link_on_expiration: true
    allow_readable_keys: false
  # Who may arm, disarm, land and reset: the certificates operator-<name> (pki init / pki add-operator write this
  # list into DIR/link.yaml); everyone else's dashboard is a viewer (telemetry and e-stop).
  operators: []
  key_prefix: blimp
  lease_ms: 1000
  retry_init_ms: 100
  retry_max_ms: 500
  open_timeout_ms: 3000
  groundstation:
    listen: ['quic/127.0.0.1:7448']
    connect: ['quic/192.168.1.50:7447']
  bridge:
    listen: ['quic/0.0.0.0:7447']
    connect: []
bridge:
  motor_port: /dev/ttyAMA1
  motor_baud: 921600
  imu_port: /dev/serial0
  imu_baud: 115200
  imu_rate_hz: 100.0
  imu_mounting: [1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0]
  resend_rate_hz: 50.0
  command_timeout_s: 0.25
  max_force_n: 0.5
  max_torque_nm: 0.01
  max_command_delay_s: 0.1
  max_command_rate_hz: 1000.0
  status_rate_hz: 5.0
  reopen_interval_s: 0.5
  imu_retry_s: 1.0
  imu_reset_gpio: 18
realism:
  mocap_rate_hz: 120.0
  mocap_latency_s: 0.0055
  mocap_latency_jitter_s: 0.0003
  position_noise_m: 0.0003
  attitude_noise_deg: 0.05
  gyro_noise_dps: 0.1
  gyro_bias_dps: [0.3, -0.2, 0.1]
  imu_rate_hz: 100.0
  imu_latency_s: 0.003
  fan_time_constant_s: 0.05
  net_weight_n: 0.014
  mismatch: {m_rb: 1.0, inertia: 1.1, added_mass: 1.15, r_z_gb: 1.1, damping_linear: 1.2, damping_angular: 1.3}
  command_latency_s: 0.002
emulator:
  physics_rate_hz: 1000.0
  start_ned: [0.0, 0.0, -1.0]
  start_yaw_deg: 0.0
  realism: lab
  seed: 1
  motive: {natnet_version: '4.1', transport: multicast, command_port: 1510, data_port: 1511, multicast_group: 239.255.42.99,
    rigid_body_id: 1, rigid_body_name: blimp, hpc_frequency: 10000000, up_axis: null}
  faults: []
  truth_rate_hz: 100.0
sim:
  physics_step_s: 0.001
  realism: ideal
  seed: 0
  start_ned: [0.0, 0.0, -1.0]
identify:
  segment_s: 2.0
  holdout_every: 4
  start_smoothing_s: 0.1
  fit_tilt: true
  max_step_s: 0.01
  fan_time_constant_s: 0.05
  command_latency_s: 0.003
  scale_position_m: 0.01
  scale_attitude_deg: 0.5
  scale_velocity_mps: 0.02
  scale_rate_dps: 2.0
  max_evaluations: 40
  max_relative_stderr: 0.2
  max_correlation: 0.95
  min_sensitivity: 0.001
telemetry: {rate_hz: 20.0, fleet_max_hz: 200.0}
log: {directory: flights, flush_interval_s: 0.1, writer: shared}   # writer: shared (one process for a fleet's logs) or per-log
dashboard: {refresh_hz: 4.0, operator: null}   # operator: your name of link.operators on an operator's machine
room:
  min_ned: [-3.0, -3.0, -3.0]
  max_ned: [3.0, 3.0, 0.0]
  blimp_radius_m: 0.4
  barriers: true
  gamma: [0.4, 0.4]
  gamma_vertical: [1.5, 1.5]
  slack_weight: 100000.0
rta:
  enabled: true
  horizon_s: 8.0
  sample_s: 0.1
  model_margin_m: 0.08
  attitude_tolerance_deg: 0.5
  separation_tolerance_m: 0.2
  actuator_lag_s: 0.05
  mocap_gap_s: 0.05
  abort_streak: 50
  recover_s: 1.0
  recover_margin_m: 0.0
  backup: {velocity_gain: 0.04, swing_damping: 0.08, altitude_gain: 0.1, climb_damping: 0.1, heading_gain: 0.002,
    yaw_damping: 0.004}
