"""MAVLink values that the installed pymavlink dialect (2.4.50, ardupilotmega + common.xml) does not
define, each with where it comes from. Everything else (commands, results, frames, modes, message
ids) is taken from pymavlink.
"""

# MAV_CMD_COMPONENT_ARM_DISARM param2: arm or disarm without the pre-arm and in-air checks (the
# common.xml description of the command; PX4 and ArduPilot both honour it)
ARM_DISARM_FORCE_MAGIC = 21196

# MAV_RESULT 6 (common.xml: the command was cancelled, e.g. a long-running one); missing from the
# installed dialect's MAV_RESULT enum, which jumps from IN_PROGRESS (5) to COMMAND_LONG_ONLY (7)
MAV_RESULT_CANCELLED = 6

# SET_ATTITUDE_TARGET type_mask bit 5 (common.xml ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET): use the
# thrust_body extension field (float[3], body FRD, after the base payload) instead of `thrust`.
# Neither the bit nor the field is in the installed dialect; the link never sets the bit (it sends
# the normalized collective `thrust`), the simulated vehicle honours it as PX4 does.
ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET = 32
