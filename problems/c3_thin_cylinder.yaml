# Class (c): three Crazyflies on a 9-point cable (robots on 1, 5, 9) carried 1 m sideways in 6 s;
# a thin vertical pole (r 2 cm) stands under the low cable point 7, its top 4 cm above it: the
# straight motion runs the cable into it (the collision-free front end finds the way round).
name: c3_thin_cylinder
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
  duration: 6.0
  start:
    robots: {cf1: [0.0, -0.5, 1.0], cf2: [0.0, 0.0, 1.05], cf3: [0.0, 0.5, 1.0]}
  goal:
    robots: {cf1: [1.0, -0.5, 1.0], cf2: [1.0, 0.0, 1.05], cf3: [1.0, 0.5, 1.0]}
constraints:
  tension_min: 0.001
  floor: 0.0
  robot_separation_min: 0.3
  clearance: {robot: 0.08, cable: 0.02}
  obstacles:
    - {type: cylinder, center: [0.5, 0.2351], radius: 0.02, z: [0.0, 0.878]}
