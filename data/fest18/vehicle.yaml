# FEST18 vehicle parameters for festgp.
# Every entry carries value, unit and source. Sources:
#   thesis  = "Model Predictive Controller for Formula Student Self-Driving Vehicle", FEST18 MPC
#             master's thesis, Tallinn University of Technology, 2022 (section numbers are the thesis's)
#   assumed = not stated in the thesis; a typical value with the reasoning given. Replace it with a
#             measurement when the team has one.
# Units are SI unless written otherwise (deg, mm and kW are converted on load).
name: FEST18

chassis:
  mass: {value: 255.0, unit: kg, source: "assumed: typical electric FS car plus driverless kit, no driver"}
  yaw_inertia: {value: 110.0, unit: kg m^2, source: "assumed: thesis used the FEST19 pendulum measurement (value not in the text); AMZ gotthard uses 110"}
  wheelbase: {value: 1.53, unit: m, source: "assumed: typical FS wheelbase (AMZ gotthard 1.53 m)"}
  front_weight_fraction: {value: 0.55, unit: "-", source: "thesis 2.2/4.4: 55 % front / 45 % rear on corner-weight scales; sets l_f = 0.45 L, l_r = 0.55 L"}
  track_width: {value: 1.20, unit: m, source: "assumed: typical FS track width"}
  cog_height: {value: 0.28, unit: m, source: "assumed: typical FS CoG height"}
  wheel_radius: {value: 0.2286, unit: m, source: "thesis 4.3.1: Hoosier 18.0x7.5-10 (18 in diameter)"}

aero:
  downforce_area: {value: 3.0, unit: m^2, source: "assumed: C_L A of an FS car with wings (thesis ignored aero)"}
  drag_area: {value: 1.3, unit: m^2, source: "assumed: C_D A of an FS car with wings"}
  centre_of_pressure_front_fraction: {value: 0.5, unit: "-", source: "assumed: centre of pressure at mid wheelbase"}
  air_density: {value: 1.2, unit: kg/m^3, source: "standard air at 20 C"}

# Hoosier 18.0x7.5-10 R25B at 12 psi, 0 deg camber: MF 5.2 pure-lateral set matching the effective
# factors of a published PAC2002 fit of FSAE TTC round 6 (team reference car.md: mu 2.93 on the belt,
# C 1.0, E -1.0 .. -0.22 and K_y 13.4 .. 34.8 kN/rad from 300 to 1000 N). festgp sign convention.
tyre_front: &hoosier_r25b
  model: {value: mf52, unit: "-", source: "thesis 4.3.4 (magic formula); MF 5.2 lateral subset"}
  fnomin: {value: 667.0, unit: N, source: "reference fit nominal load"}
  pcy1: {value: 1.0, unit: "-", source: "TTC round 6 reference fit (car.md)"}
  pdy1: {value: 2.93, unit: "-", source: "TTC round 6 reference fit (car.md), test belt"}
  pdy2: {value: 0.0, unit: "-", source: "TTC round 6 reference fit (car.md): mu_y constant over load at 12 psi"}
  pey1: {value: -0.59, unit: "-", source: "TTC round 6 reference fit (car.md): E at 667 N"}
  pey2: {value: 0.74, unit: "-", source: "TTC round 6 reference fit (car.md): E from -1.0 at 300 N to -0.22 at 1000 N"}
  pky1: {value: 60.66, unit: "-", source: "TTC round 6 reference fit (car.md): K_y 26.8 kN/rad at 667 N"}
  pky2: {value: 2.641, unit: "-", source: "TTC round 6 reference fit (car.md): K_y 13.4 kN/rad at 300 N, 34.8 at 1000 N"}
  lmuy: {value: 0.6, unit: "-", source: "assumed: belt-to-asphalt friction scaling 0.55-0.7 (car.md), road mu about 1.76"}
tyre_rear: *hoosier_r25b

steering:
  ackermann_table: {value: ackermann_table.csv, unit: file, source: "thesis appendix 2 (LISA 2, Tabel 1): rack travel vs wheel angles"}
  offset: {value: 0.0, unit: deg, source: "assumed: no calibration offset known (thesis 4.1: the map was never validated)"}
  gain: {value: 1.0, unit: "-", source: "assumed: no calibration gain error known"}
  max_rate: {value: 1.0, unit: rad/s, source: "assumed: steering actuator rate at the wheels"}
  dead_time: {value: 0.150, unit: s, source: "thesis 5.2.9: steering actuator answers about 150 ms late (measured on the car)"}

drivetrain:
  motor_count: {value: 4, unit: "-", source: "thesis 2.2: 4WD, one motor per wheel"}
  motor_power: {value: 35.0, unit: kW, source: "thesis 2.2"}
  motor_torque: {value: 26.0, unit: N m, source: "thesis 2.2"}
  gear_ratio: {value: 12.0, unit: "-", source: "assumed: typical wheel-hub planetary ratio of FS 4WD cars"}
  max_power: {value: 80.0, unit: kW, source: "thesis 2.2: 80 kW usable at once"}
  top_speed: {value: 110.0, unit: km/h, source: "thesis 2.2"}

localization:
  latency: {value: 0.100, unit: s, source: "thesis 2.2/5.2.9: SLAM pose about 100 ms late"}
  rate: {value: 10.0, unit: Hz, source: "thesis 4.7: SLAM at 10 Hz"}

limits:
  lateral_velocity_max: {value: 1.5, unit: m/s, source: "thesis 5.2.8: |v_y| <= 1.5 m/s"}
  linear_tyre_slip_max: {value: 3.0, unit: deg, source: "thesis 4.3.3: linear tyre valid within +-3 deg"}

model:
  blend_speed_low: {value: 3.0, unit: m/s, source: "festgp: purely kinematic below this speed (slip angles singular at v_x -> 0)"}
  blend_speed_high: {value: 5.0, unit: m/s, source: "festgp: purely dynamic above this speed (thesis 4.7: models coincide at low speed)"}
  min_speed: {value: 1.0, unit: m/s, source: "festgp: smooth floor on v_x inside the slip-angle formula"}
  longitudinal_load_transfer: {value: true, unit: bool, source: "festgp: axle loads shift by m a h / L (thesis assumed none)"}
