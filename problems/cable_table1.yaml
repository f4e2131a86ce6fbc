# The paper's identified cable (Table I): a 1 m, 7 g cable discretized into n = 6 points
# (7 g / 6 = 1.16 g each), its rest lengths (the mean measured segment lengths), the identified
# stiffness of each segment and a common viscous damping.
#
# The cable: block is the part meant for users: paste it into a problem file, or give this file
# as the CABLE.yaml of the identification commands:
#   cableplan synth-data --config problems/cable_table1.yaml --out data.csv
#   cableplan identify data.csv --config problems/cable_table1.yaml --out result.yaml
# (identify uses points, mass and rest_length; stiffness and damping only with --init config).
# The rest of the file makes it a complete problem (two Crazyflies hold the ends and move the
# cable 0.5 m sideways, rest to rest) so that `cableplan check`/`solve` accept it too.
name: cable_table1
cable:
  points: 6
  mass: 1.16e-3                                            # kg per point
  rest_length: [0.1950, 0.1942, 0.1827, 0.1943, 0.1977]    # m, segments 1..5
  stiffness: [11.312, 5.411, 15.519, 7.008, 14.477]        # N/m
  damping: 0.002                                           # N s/m, every point
robots:
  - {name: cf1, point: 1, mass: 0.032, inertia: [1.66e-5, 1.66e-5, 2.93e-5], thrust_max: 0.60}
  - {name: cf2, point: 6, mass: 0.032, inertia: [1.66e-5, 1.66e-5, 2.93e-5], thrust_max: 0.60}
task:
  duration: 5.0
  start:
    robots: {cf1: [0.0, -0.2, 1.0], cf2: [0.0, 0.2, 1.0]}
  goal:
    robots: {cf1: [0.5, -0.2, 1.0], cf2: [0.5, 0.2, 1.0]}
