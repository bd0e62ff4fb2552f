# One module of an assembled arm, as discovered on the bus.
#
# uid               unique id of the module (unsigned 64-bit, e.g. MAC-derived).
# type_name         the module's type, e.g. "a", "b", "c" in the paper's examples (ASCII).
# parent            index in ModuleChain.modules (bus order) of the module this one is mounted
#                   on; -1 = mounted on the base. Always smaller than this module's own index.
# parent_connector  output connector of the parent it is plugged into; 0 for single-output
#                   modules and for the module on the base.
# blob              the raw parameter blob read from the module, unchanged (see docs/blob_format.md).
# proximal          decoded parameters of the proximal part (input frame to joint point PJ).
# joint             decoded joint parameters.
# distal            decoded parameters of the distal part of output connector 0 (PJ to that
#                   connector's frame).
# extra_outputs     decoded distal parts of output connectors 1, 2, ... (empty for a
#                   single-output module); the module has 1 + len(extra_outputs) connectors.

uint64 uid
string type_name
int32 parent
uint8 parent_connector
uint8[] blob
PartParameters proximal
JointParameters joint
PartParameters distal
PartParameters[] extra_outputs
