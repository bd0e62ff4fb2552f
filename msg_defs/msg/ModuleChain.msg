# The assembled arm as discovery learned it: published (transient local) only
# when every module answered with a valid blob and the chain is complete.
#
# configuration_id  changes whenever the assembly changes: 16 hex digits of a
#                   BLAKE2b hash over the ordered (parent, connector, blob) list.
# source            the bus it was discovered on: "topics" or "can".
# modules           base first; each carries its raw blob, its decoded record and its parent.

std_msgs/Header header
string configuration_id
string source
ModuleDescriptor[] modules
