"""MAVLink values that the installed pymavlink dialect does not define, each with where it comes
from. Everything else (commands, results, frames, modes, message ids) is taken from pymavlink.
"""

# MAV_CMD_COMPONENT_ARM_DISARM param2: arm or disarm without the pre-arm and in-air checks (the
# common.xml description of the command; PX4 and ArduPilot both honour it)
ARM_DISARM_FORCE_MAGIC = 21196
