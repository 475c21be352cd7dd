# The DQ-NMPC paper's flight arena: an 11 m x 4.5 m x 3.65 m net, centred on the world origin
# (world ENU, m), floor at z = 0. The margin keeps the vehicle (and the NMPC's prediction) that
# far from the walls and the ceiling; see docs/flight.md ("Arena").
min: [-5.5, -2.25, 0.0]
max: [5.5, 2.25, 3.65]
margin_m: 0.5
