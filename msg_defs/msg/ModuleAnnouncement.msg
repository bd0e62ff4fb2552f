# One module answering discovery on the simulated (topic) module bus.
#
# Published by each module on modrobot/bus/announce when discovery asks
# (modrobot/bus/request) and every heartbeat period, so discovery notices
# modules that appear and disappear. The position comes from the enable line:
# the module enabled first is position 0 (mounted on the base), and a module
# only answers once the module it hangs on has enabled it. On a tree the
# positions are depth first, the children of a module in connector order, each
# subtree numbered completely before the next connector (bus order: every
# parent before its children; modrobot_ros.discovery.bus_order).
#
# uid                unique id of the module (also inside the blob; they must agree).
# position           place in bus order, 0 = mounted on the base.
# parent             position of the module this one is mounted on, -1 = the base.
# parent_connector   output connector of the parent it is plugged into; 0 for single-output
#                    modules and for the module on the base.
# has_successor      true if something is plugged into any of this module's output connectors.
# connected_outputs  this module's output connectors that something is plugged into (each
#                    once, any order). Empty with has_successor true means connector 0 only
#                    (what a sender that predates trees means); empty with has_successor
#                    false: nothing is plugged in.
# blob               the module's parameter blob (docs/blob_format.md).

builtin_interfaces/Time stamp
uint64 uid
uint32 position
int32 parent
uint8 parent_connector
bool has_successor
uint8[] connected_outputs
uint8[] blob
