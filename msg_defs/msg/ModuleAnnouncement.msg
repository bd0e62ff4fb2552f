# One module answering discovery on the simulated (topic) module bus.
#
# Published by each module on modrobot/bus/announce when discovery asks
# (modrobot/bus/request) and every heartbeat period, so discovery notices
# modules that appear and disappear. The position comes from the daisy-chained
# enable line: the module enabled first is position 0 (mounted on the base),
# and a module only answers once its predecessor has enabled it.
#
# uid               unique id of the module (also inside the blob; they must agree).
# position          place along the chain, 0 = mounted on the base.
# parent            position of the module this one is mounted on, -1 = the base.
# parent_connector  output connector of the parent it is plugged into; 0 for single-output modules.
# has_successor     true if something is plugged into this module's output connector.
# blob              the module's parameter blob (docs/blob_format.md).

builtin_interfaces/Time stamp
uint64 uid
uint32 position
int32 parent
uint8 parent_connector
bool has_successor
uint8[] blob
