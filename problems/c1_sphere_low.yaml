# Class (c1): the Table I cable carried 1.6 m in 5 s; a sphere (r 8 cm) at the height of the
# cable's lowest points, mid-route, right on the straight path.
name: c1_sphere_low
cable:
  points: 6
  mass: 1.16e-3
  rest_length: [0.1950, 0.1942, 0.1827, 0.1943, 0.1977]
  stiffness: [11.312, 5.411, 15.519, 7.008, 14.477]
  damping: 0.002
robots:
  - {name: cf1, point: 1, mass: 0.032, inertia: [1.66e-5, 1.66e-5, 2.93e-5], thrust_max: 0.60, thrust_min: 0.05, tilt_max_deg: 35, body_rate_max: 10.0}
  - {name: cf2, point: 6, mass: 0.032, inertia: [1.66e-5, 1.66e-5, 2.93e-5], thrust_max: 0.60, thrust_min: 0.05, tilt_max_deg: 35, body_rate_max: 10.0}
task:
  duration: 5.0
  start:
    robots: {cf1: [0.0, -0.2, 1.0], cf2: [0.0, 0.2, 1.0]}
  goal:
    robots: {cf1: [1.6, -0.2, 1.0], cf2: [1.6, 0.2, 1.0]}
constraints:
  tension_min: 0.001
  floor: 0.0
  robot_separation_min: 0.25
  clearance: {robot: 0.10, cable: 0.02}
  obstacles:
    - {type: sphere, center: [0.8, 0.0, 0.6216], radius: 0.08}
objective:
  snap: 1.0
