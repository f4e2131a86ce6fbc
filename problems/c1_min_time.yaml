# Class (c1), the paper's Table I cable: move 1 m as fast as the Crazyflies allow
# (free duration, time-weighted objective).
name: c1_min_time
cable:
  points: 6
  mass: 1.16e-3
  rest_length: [0.1950, 0.1942, 0.1827, 0.1943, 0.1977]
  stiffness: [11.312, 5.411, 15.519, 7.008, 14.477]
  damping: 0.002
robots:
  - {name: cf1, point: 1, mass: 0.032, thrust_max: 0.60, thrust_min: 0.05, tilt_max_deg: 30, body_rate_max: 6.0}
  - {name: cf2, point: 6, mass: 0.032, thrust_max: 0.60, thrust_min: 0.05, tilt_max_deg: 30, body_rate_max: 6.0}
task:
  duration: {min: 1.0, max: 12.0}
  start:
    robots: {cf1: [0.0, -0.2, 1.0], cf2: [0.0, 0.2, 1.0]}
  goal:
    robots: {cf1: [1.0, -0.2, 1.0], cf2: [1.0, 0.2, 1.0]}
constraints:
  tension_min: 0.001
  floor: 0.0
  robot_separation_min: 0.25
objective:
  snap: 0.01
  time: 1.0
solver:
  init: ruckig
