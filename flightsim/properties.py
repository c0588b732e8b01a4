"""The one catalogue of JSBSim property names used anywhere in the project.

No other module may spell a JSBSim property string: import the constant from here. Units are
JSBSim's own (feet, pounds, slugs, knots) and are in each name; flightsim.aircraft converts to SI.
"""

# --- simulation -------------------------------------------------------------------------------
SIM_TIME_S = "simulation/sim-time-sec"  # simulated time since run_ic, s

# --- initial conditions (read by run_ic) ------------------------------------------------------
IC_LAT_GEOD_DEG = "ic/lat-geod-deg"  # initial geodetic latitude, deg
IC_LON_GC_DEG = "ic/long-gc-deg"  # initial longitude, deg
IC_H_SL_FT = "ic/h-sl-ft"  # initial altitude above sea level (the WGS-84 ellipsoid), ft
IC_TERRAIN_ELEVATION_FT = "ic/terrain-elevation-ft"  # terrain height above sea level, ft
IC_PSI_TRUE_RAD = "ic/psi-true-rad"  # initial true heading, rad
IC_THETA_RAD = "ic/theta-rad"  # initial pitch attitude, rad
IC_PHI_RAD = "ic/phi-rad"  # initial bank angle, rad
IC_ALPHA_RAD = "ic/alpha-rad"  # initial angle of attack, rad
IC_BETA_RAD = "ic/beta-rad"  # initial sideslip, rad
IC_GAMMA_RAD = "ic/gamma-rad"  # initial flight-path angle, rad
IC_VT_FPS = "ic/vt-fps"  # initial true airspeed, ft/s
IC_P_RAD_S = "ic/p-rad_sec"  # initial body roll rate, rad/s
IC_Q_RAD_S = "ic/q-rad_sec"  # initial body pitch rate, rad/s
IC_R_RAD_S = "ic/r-rad_sec"  # initial body yaw rate, rad/s

# --- position ---------------------------------------------------------------------------------
POS_LAT_GEOD_DEG = "position/lat-geod-deg"  # geodetic latitude, deg
POS_LON_DEG = "position/long-gc-deg"  # longitude, deg
POS_GEOD_ALT_FT = "position/geod-alt-ft"  # height above the WGS-84 ellipsoid, ft
POS_H_AGL_FT = "position/h-agl-ft"  # height above the terrain, ft
POS_TERRAIN_ELEVATION_ASL_FT = "position/terrain-elevation-asl-ft"  # terrain height, ft

# --- attitude (local NED to body, Z-Y-X Euler angles) -----------------------------------------
ATT_PHI_RAD = "attitude/phi-rad"  # roll, rad
ATT_THETA_RAD = "attitude/theta-rad"  # pitch, rad
ATT_PSI_RAD = "attitude/psi-rad"  # yaw (true heading), rad

# --- velocities -------------------------------------------------------------------------------
VEL_NORTH_FPS = "velocities/v-north-fps"  # ground velocity, north, ft/s
VEL_EAST_FPS = "velocities/v-east-fps"  # ground velocity, east, ft/s
VEL_DOWN_FPS = "velocities/v-down-fps"  # ground velocity, down, ft/s
VEL_U_AERO_FPS = "velocities/u-aero-fps"  # air-relative velocity, body x, ft/s
VEL_V_AERO_FPS = "velocities/v-aero-fps"  # air-relative velocity, body y, ft/s
VEL_W_AERO_FPS = "velocities/w-aero-fps"  # air-relative velocity, body z, ft/s
VEL_VT_FPS = "velocities/vt-fps"  # true airspeed, ft/s
VEL_P_RAD_S = "velocities/p-rad_sec"  # body roll rate, rad/s
VEL_Q_RAD_S = "velocities/q-rad_sec"  # body pitch rate, rad/s
VEL_R_RAD_S = "velocities/r-rad_sec"  # body yaw rate, rad/s

# --- aerodynamics -----------------------------------------------------------------------------
AERO_ALPHA_RAD = "aero/alpha-rad"  # angle of attack, rad
AERO_BETA_RAD = "aero/beta-rad"  # sideslip angle, rad

# --- accelerations and forces -----------------------------------------------------------------
ACC_UDOT_FTPS2 = "accelerations/udot-ft_sec2"  # body x acceleration, ft/s^2 (computed last in a step)
FORCE_BX_TOTAL_LBS = "forces/fbx-total-lbs"  # non-gravitational force, body x, lbf
FORCE_BY_TOTAL_LBS = "forces/fby-total-lbs"  # non-gravitational force, body y, lbf
FORCE_BZ_TOTAL_LBS = "forces/fbz-total-lbs"  # non-gravitational force, body z, lbf
INERTIA_MASS_SLUGS = "inertia/mass-slugs"  # total mass, slug

# --- atmosphere, wind and turbulence ----------------------------------------------------------
ATMO_RHO_SLUGS_FT3 = "atmosphere/rho-slugs_ft3"  # air density, slug/ft^3
ATMO_WIND_NORTH_FPS = "atmosphere/wind-north-fps"  # steady wind (air moving towards) north, ft/s
ATMO_WIND_EAST_FPS = "atmosphere/wind-east-fps"  # steady wind east, ft/s
ATMO_WIND_DOWN_FPS = "atmosphere/wind-down-fps"  # steady wind down, ft/s
ATMO_TOTAL_WIND_NORTH_FPS = "atmosphere/total-wind-north-fps"  # steady wind + turbulence, north, ft/s
ATMO_TOTAL_WIND_EAST_FPS = "atmosphere/total-wind-east-fps"  # steady wind + turbulence, east, ft/s
ATMO_TOTAL_WIND_DOWN_FPS = "atmosphere/total-wind-down-fps"  # steady wind + turbulence, down, ft/s
ATMO_TURB_TYPE = "atmosphere/turb-type"  # 0 none, 1 standard, 2 Culp, 3 MIL-spec Dryden, 4 Tustin
ATMO_TURB_MILSPEC_SEVERITY = "atmosphere/turbulence/milspec/severity"  # 0 off .. 7 (MIL-F-8785C)
ATMO_TURB_MILSPEC_W20_FPS = "atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"  # ft/s
ATMO_RANDOM_SEED = "atmosphere/randomseed"  # seed of the turbulence generator

# --- flight control system --------------------------------------------------------------------
FCS_AILERON_CMD_NORM = "fcs/aileron-cmd-norm"  # aileron command, [-1, 1], > 0 rolls right
FCS_ELEVATOR_CMD_NORM = "fcs/elevator-cmd-norm"  # elevator command, [-1, 1], > 0 nose down
FCS_RUDDER_CMD_NORM = "fcs/rudder-cmd-norm"  # rudder command, [-1, 1], > 0 nose left
FCS_THROTTLE_CMD_NORM = "fcs/throttle-cmd-norm"  # throttle command, [0, 1]
FCS_THROTTLE_POS_NORM = "fcs/throttle-pos-norm"  # throttle seen by the motor, [0, 1]
FCS_AILERON_POS_RAD = "fcs/aileron-pos-rad"  # aileron deflection after the servo, rad
FCS_ELEVATOR_POS_RAD = "fcs/elevator-pos-rad"  # elevator deflection after the servo, rad
FCS_RUDDER_POS_RAD = "fcs/rudder-pos-rad"  # rudder deflection after the servo, rad

# --- propulsion -------------------------------------------------------------------------------
PROP_RPM = "propulsion/engine/propeller-rpm"  # propeller speed, rev/min
PROP_THRUST_LBS = "propulsion/engine/thrust-lbs"  # propeller thrust, lbf
MOTOR_CURRENT_A = "propulsion/engine/current-amperes"  # motor current, A
