# What discovery currently knows about the bus (transient local, on every change).
#
# A consumer that must never act on an outdated chain (the controller) holds
# whenever state != COMPLETE or configuration_id differs from its model's.
#
# state             SCANNING: waiting for modules; COMPLETE: the published chain
#                   matches the bus; FAULT: a module failed (see message and /diagnostics).
# configuration_id  id of the chain that matches the bus, empty unless COMPLETE.
# modules_seen      modules currently answering.
# message           human-readable reason, e.g. "module 0x... at position 2: bad blob: ..." or
#                   "module 0x... at position 0: incomplete tree: module 0x... at position 0
#                   reports a child on connector 1 but nobody answered from there".

uint8 SCANNING=0
uint8 COMPLETE=1
uint8 FAULT=2

std_msgs/Header header
uint8 state
string configuration_id
uint32 modules_seen
string message
