# Class (c) with three Crazyflies on a 9-point cable (robots on 1, 5 and 9), carried 2 m
# between two vertical poles and under a box-shaped beam.
name: c3_obstacles
cable:
  points: 9
  mass: 1.5e-3
  rest_length: 0.16
  stiffness: 12.0
  damping: 0.002
robots:
  - {name: cf1, point: 1, mass: 0.032, thrust_max: 0.62, thrust_min: 0.05, tilt_max_deg: 35}
  - {name: cf2, point: 5, mass: 0.032, thrust_max: 0.62, thrust_min: 0.05, tilt_max_deg: 35}
  - {name: cf3, point: 9, mass: 0.032, thrust_max: 0.62, thrust_min: 0.05, tilt_max_deg: 35}
task:
  duration: 8.0
  start:
    robots: {cf1: [0.0, -0.5, 1.0], cf2: [0.0, 0.0, 1.05], cf3: [0.0, 0.5, 1.0]}
  goal:
    robots: {cf1: [2.0, -0.5, 1.0], cf2: [2.0, 0.0, 1.05], cf3: [2.0, 0.5, 1.0]}
constraints:
  tension_min: 0.001
  floor: 0.0
  robot_separation_min: 0.3
  clearance: {robot: 0.08, cable: 0.02}
  obstacles:
    - {type: cylinder, center: [1.0, 0.85], radius: 0.1, z: [0.0, 2.0]}
    - {type: cylinder, center: [1.0, -0.85], radius: 0.1, z: [0.0, 2.0]}
    - {type: box, min: [0.9, -0.3, 1.35], max: [1.1, 0.3, 1.6]}
