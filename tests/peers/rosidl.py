"""ROS 2 interface definitions (.msg / .srv) turned into Eclipse Cyclone DDS (Python)
types at run time, declared the way rmw_cyclonedds_cpp declares them on the wire.

* A message `pkg/msg/Name` is the final (non-extensible) struct
  `pkg::msg::dds_::Name_`, classic CDR (XCDR1), fields in .msg order.
* A service `pkg/srv/Name` is two such structs, `pkg::srv::dds_::Name_Request_` and
  `pkg::srv::dds_::Name_Response_`.  rmw_cyclonedds puts a 16-byte request header
  in front of the request/response fields of both (see `request_header_type` below),
  so the structs built here have that header as their first member.

Types come from the project's interface package folders (`msg/`, with a package.xml
naming the package) plus the few standard ROS 2 types below, so a peer can speak every
heapflow message without generated code and without a ROS installation.  None of this
is heapflow code: it is written from the ROS 2 interface definitions and the
rmw_cyclonedds sources only."""
import os
import re
import types as pytypes
from dataclasses import dataclass

from cyclonedds.idl import IdlStruct
import cyclonedds.idl.annotations as annotate
import cyclonedds.idl.types as t

# Standard interfaces heapflow uses or that a ROS 2 graph carries (ROS 2 Jazzy text,
# comments dropped).  rmw_dds_common/Gid is 16 bytes since Jazzy (24 before).
STANDARD_MSGS = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "builtin_interfaces/Duration": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "rosgraph_msgs/Clock": "builtin_interfaces/Time clock\n",
    "sensor_msgs/PointField":
        "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\n"
        "uint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n"
        "string name\nuint32 offset\nuint8 datatype\nuint32 count\n",
    "sensor_msgs/PointCloud2":
        "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n"
        "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
    "rcl_interfaces/Log":
        "byte DEBUG=10\nbyte INFO=20\nbyte WARN=30\nbyte ERROR=40\nbyte FATAL=50\n"
        "builtin_interfaces/Time stamp\nuint8 level\nstring name\nstring msg\n"
        "string file\nstring function\nuint32 line\n",
    "rcl_interfaces/ParameterType":
        "uint8 PARAMETER_NOT_SET=0\nuint8 PARAMETER_BOOL=1\nuint8 PARAMETER_INTEGER=2\n"
        "uint8 PARAMETER_DOUBLE=3\nuint8 PARAMETER_STRING=4\nuint8 PARAMETER_BYTE_ARRAY=5\n"
        "uint8 PARAMETER_BOOL_ARRAY=6\nuint8 PARAMETER_INTEGER_ARRAY=7\n"
        "uint8 PARAMETER_DOUBLE_ARRAY=8\nuint8 PARAMETER_STRING_ARRAY=9\n",
    "rcl_interfaces/ParameterValue":
        "uint8 type\nbool bool_value\nint64 integer_value\nfloat64 double_value\n"
        "string string_value\nbyte[] byte_array_value\nbool[] bool_array_value\n"
        "int64[] integer_array_value\nfloat64[] double_array_value\n"
        "string[] string_array_value\n",
    "rcl_interfaces/Parameter": "string name\nParameterValue value\n",
    "rcl_interfaces/SetParametersResult": "bool successful\nstring reason\n",
    "rcl_interfaces/ParameterEvent":
        "builtin_interfaces/Time stamp\nstring node\nParameter[] new_parameters\n"
        "Parameter[] changed_parameters\nParameter[] deleted_parameters\n",
    "rmw_dds_common/Gid": "uint8[16] data\n",
    "rmw_dds_common/NodeEntitiesInfo":
        "string<=256 node_namespace\nstring<=256 node_name\nGid[] reader_gid_seq\n"
        "Gid[] writer_gid_seq\n",
    "rmw_dds_common/ParticipantEntitiesInfo":
        "Gid gid\nNodeEntitiesInfo[] node_entities_info_seq\n",
}

STANDARD_SRVS = {
    "rcl_interfaces/SetParameters": "Parameter[] parameters\n---\nSetParametersResult[] results\n",
    "rcl_interfaces/GetParameters": "string[] names\n---\nParameterValue[] values\n",
    "rcl_interfaces/ListParameters":
        "uint64 DEPTH_RECURSIVE=0\nstring[] prefixes\nuint64 depth\n---\n"
        "ListParametersResult result\n",
}
STANDARD_SRVS["rcl_interfaces/DescribeParameters"] = (
    "string[] names\n---\nParameterDescriptor[] descriptors\n")
STANDARD_SRVS["rcl_interfaces/GetParameterTypes"] = "string[] names\n---\nuint8[] types\n"
STANDARD_MSGS["rcl_interfaces/ListParametersResult"] = "string[] names\nstring[] prefixes\n"
STANDARD_MSGS["rcl_interfaces/FloatingPointRange"] = (
    "float64 from_value\nfloat64 to_value\nfloat64 step\n")
STANDARD_MSGS["rcl_interfaces/IntegerRange"] = "int64 from_value\nint64 to_value\nuint64 step\n"
STANDARD_MSGS["rcl_interfaces/ParameterDescriptor"] = (
    "string name\nuint8 type\nstring description\nstring additional_constraints\n"
    "bool read_only\nbool dynamic_typing\nFloatingPointRange[<=1] floating_point_range\n"
    "IntegerRange[<=1] integer_range\n")

PRIMITIVES = {
    "bool": bool, "byte": t.uint8, "char": t.uint8,
    "int8": t.int8, "uint8": t.uint8, "int16": t.int16, "uint16": t.uint16,
    "int32": t.int32, "uint32": t.uint32, "int64": t.int64, "uint64": t.uint64,
    "float32": t.float32, "float64": t.float64, "string": str, "wstring": str,
}

FIELD_RE = re.compile(r"^(?P<base>[A-Za-z][\w/]*)(?:<=(?P<strbound>\d+))?"
                      r"(?:\[(?P<bounded><=)?(?P<n>\d*)\])?$")


def fields_of(text):
    """(type, name) of each field of a .msg text, constants and defaults skipped."""
    out = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        ftype, _, rest = line.partition(" ")
        rest = rest.strip()
        if not rest:
            raise ValueError(f"cannot parse line {raw!r}")
        name = re.split(r"[\s=]", rest, maxsplit=1)[0]
        if "=" in rest.split(None, 1)[0] or rest[len(name):].lstrip().startswith("="):
            continue  # a constant: NAME=value
        out.append((ftype, name))
    return out


def _new_struct(py_name, typename, annotations):
    ns = {"__annotations__": dict(annotations), "__module__": __name__}
    cls = pytypes.new_class(py_name, (IdlStruct,), {"typename": typename},
                            lambda d: d.update(ns))
    return annotate.final(dataclass(cls))


def request_header_type():
    """rmw_cyclonedds's service header, put before the fields of every request and
    response (rmw_cyclonedds_cpp/src/serdata.hpp, branch jazzy):

        typedef struct cdds_request_header { uint64_t guid; int64_t seq; } cdds_request_header_t;

    Serialization.cpp writes it raw as the first 16 bytes of the CDR body (guid, then
    seq), then the request/response members.  A client sets guid = the instance
    handle of its request writer and seq = a counter (rmw_node.cpp rmw_send_request);
    the service copies both into its reply (rmw_send_response), and the client keeps
    only replies whose guid is its own (rmw_take_response_request)."""
    return _HEADER


_HEADER = _new_struct("cdds_request_header_t", "rmw_cyclonedds::cdds_request_header_t",
                      {"guid": t.uint64, "seq": t.int64})


class Registry:
    """Interface definitions by name, built into Cyclone types on first use."""

    def __init__(self, msg_dirs=()):
        self.msg_text = dict(STANDARD_MSGS)
        self.srv_text = dict(STANDARD_SRVS)
        self._built = {}
        for d in msg_dirs:
            pkg = package_name(d)
            for root, _, files in os.walk(d):
                for f in sorted(files):
                    path = os.path.join(root, f)
                    if f.endswith(".msg"):
                        self.msg_text[f"{pkg}/{f[:-4]}"] = open(path).read()
                    elif f.endswith(".srv"):
                        self.srv_text[f"{pkg}/{f[:-4]}"] = open(path).read()

    @staticmethod
    def _key(name, kind):
        """'pkg/Name' or 'pkg/<kind>/Name' -> ('pkg', 'Name')."""
        parts = name.strip("/").split("/")
        if len(parts) == 3 and parts[1] == kind:
            return parts[0], parts[2]
        if len(parts) == 2:
            return parts[0], parts[1]
        raise ValueError(f"not a {kind} type name: {name!r} (want pkg/{kind}/Name)")

    def msg(self, name):
        """The Cyclone type of message `name` ('pkg/msg/Name' or 'pkg/Name')."""
        pkg, base = self._key(name, "msg")
        key = ("msg", pkg, base)
        if key not in self._built:
            text = self.msg_text.get(f"{pkg}/{base}")
            if text is None:
                raise KeyError(f"no definition of {pkg}/msg/{base}; known: "
                               f"{sorted(self.msg_text)}")
            self._built[key] = _new_struct(base, dds_type_name(f"{pkg}/msg/{base}"),
                                           self._annotations(pkg, text))
        return self._built[key]

    def srv(self, name, header=True):
        """(Request, Response) Cyclone types of service `name`, each with the
        rmw_cyclonedds request header as first member, named `header`; with
        header=False the bare request/response structs, as rmw_fastrtps sends them (it
        carries the request id in the RTPS sample identity instead)."""
        pkg, base = self._key(name, "srv")
        key = ("srv", pkg, base, header)
        if key not in self._built:
            text = self.srv_text.get(f"{pkg}/{base}")
            if text is None:
                raise KeyError(f"no definition of {pkg}/srv/{base}; known: "
                               f"{sorted(self.srv_text)}")
            req_text, sep, resp_text = text.partition("\n---")
            if not sep:
                raise ValueError(f"{pkg}/srv/{base}: no --- line")
            built = []
            for suffix, part in (("Request", req_text), ("Response", resp_text)):
                ann = {"header": _HEADER} if header else {}
                for fname, ftype in self._annotations(pkg, part).items():
                    if fname == "header":
                        raise ValueError(f"{pkg}/srv/{base}: a field named header")
                    ann[fname] = ftype
                built.append(_new_struct(f"{base}_{suffix}",
                                         f"{pkg}::srv::dds_::{base}_{suffix}_", ann))
            self._built[key] = tuple(built)
        return self._built[key]

    def _annotations(self, pkg, text):
        return {name: self._field_type(pkg, ftype) for ftype, name in fields_of(text)}

    def _field_type(self, pkg, spec):
        m = FIELD_RE.match(spec)
        if not m:
            raise ValueError(f"cannot parse field type {spec!r}")
        base, bounded, n = m.group("base"), m.group("bounded"), m.group("n")
        if base in PRIMITIVES:
            el = PRIMITIVES[base]
        else:
            if base == "Header":
                base = "std_msgs/Header"
            elif "/" not in base:
                base = f"{pkg}/{base}"
            el = self.msg(base)
        if m.group(0).endswith("]"):
            if n and not bounded:
                return t.array[el, int(n)]
            if n:
                return t.sequence[el, int(n)]
            return t.sequence[el]
        return el


def package_name(folder):
    """An interface package's name: package.xml's <name>, else the folder name."""
    px = os.path.join(folder, "package.xml")
    if os.path.exists(px):
        m = re.search(r"<name>\s*([^<\s]+)\s*</name>", open(px).read())
        if m:
            return m.group(1)
    return os.path.basename(os.path.abspath(folder))


def dds_type_name(ros_type):
    """ROS message type -> DDS type name (`pkg/msg/T` -> `pkg::msg::dds_::T_`)."""
    pkg, _, name = ros_type.partition("/msg/")
    return f"{pkg}::msg::dds_::{name}_"


def dds_topic(ros_topic):
    """ROS topic name -> DDS topic name (`/profile` -> `rt/profile`)."""
    return "rt/" + ros_topic.lstrip("/")


def service_topics(service):
    """ROS service name -> (request topic, reply topic) as rmw_cyclonedds names them:
    `rq` + name + `Request`, `rr` + name + `Reply` (rmw_node.cpp make_fqtopic)."""
    s = "/" + service.strip("/")
    return f"rq{s}Request", f"rr{s}Reply"


def to_plain(obj):
    """A decoded sample as plain Python data (dicts, lists, numbers, strings)."""
    if hasattr(obj, "__dataclass_fields__"):
        return {k: to_plain(getattr(obj, k)) for k in obj.__dataclass_fields__}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, (bytes, bytearray)):
        return list(obj)
    return obj
