# The synthesised model of the discovered arm (transient local), enough to
# rebuild it exactly: D-H table with link dynamics, joints, base and gravity.
#
# configuration_id  the chain it was synthesised from (ModuleChain.configuration_id).
# joint_names       joint_1 .. joint_N, chain order; JointState and effort commands use this order.
# joints            per joint: type, delta (unused here, 0), friction FJ and limits (JointParameters).
# dh                N+1 rows, the first fixed to the base (DHParameters).
# world2base        pose of the first module's input frame in the world, 4x4 row-major.
# gravity           gravity in the world frame, m/s^2.
# module_uids       uids of the modules, base first.

std_msgs/Header header
string configuration_id
string[] joint_names
JointParameters[] joints
DHParameters[] dh
float64[16] world2base
float64[3] gravity
uint64[] module_uids
