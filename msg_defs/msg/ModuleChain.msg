# The assembled arm (a serial chain or a tree) as discovery learned it: published
# (transient local) only when every module answered with a valid blob and the
# assembly is complete (docs/trees.md).
#
# configuration_id  changes whenever the assembly changes: 16 hex digits of a
#                   BLAKE2b hash over the ordered (parent, connector, blob) list.
# source            the bus it was discovered on: "topics" or "can".
# modules           in bus order, base first, every parent before its children; each carries
#                   its raw blob, its decoded record, its parent's index and connector.

std_msgs/Header header
string configuration_id
string source
ModuleDescriptor[] modules
