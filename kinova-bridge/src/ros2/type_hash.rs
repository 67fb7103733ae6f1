//! REP-2011 type hashes (`RIHS01_…`), computed as rosidl's
//! `calculate_type_hash` does: the SHA-256 of a canonical JSON type
//! description (the type's fields, then every type it references, sorted by
//! name; default values left out), written like Python's
//! `json.dumps(..., separators=(', ', ': '))`. rmw_zenoh puts the hash in
//! every key and liveliness token, and a subscriber ignores a key whose hash
//! differs, so it is computed here from the message definitions rather than
//! copied, and tested against hashes published by ROS 2 itself.

use sha2::{Digest, Sha256};

/// `type_description_interfaces/msg/FieldType` ids.
pub mod field_type {
    /// A nested message.
    pub const NESTED: u8 = 1;
    /// `int32`.
    pub const INT32: u8 = 6;
    /// `uint32`.
    pub const UINT32: u8 = 7;
    /// `float64`.
    pub const DOUBLE: u8 = 11;
    /// `string`.
    pub const STRING: u8 = 17;
    /// Offset of an unbounded sequence (`T[]`) over the element's id.
    pub const UNBOUNDED_SEQUENCE: u8 = 144;
}

/// One field of a type description.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    /// Field name.
    pub name: &'static str,
    /// [`field_type`] id.
    pub type_id: u8,
    /// The nested type's name (`pkg/msg/Name`), or `""`.
    pub nested: &'static str,
}

/// A message type's description: its name and fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TypeDescription {
    /// `pkg/msg/Name`.
    pub name: &'static str,
    /// Fields in declaration order.
    pub fields: &'static [Field],
}

const fn plain(name: &'static str, type_id: u8) -> Field {
    Field {
        name,
        type_id,
        nested: "",
    }
}

const fn nested(name: &'static str, ty: &'static str) -> Field {
    Field {
        name,
        type_id: field_type::NESTED,
        nested: ty,
    }
}

const fn nested_seq(name: &'static str, ty: &'static str) -> Field {
    Field {
        name,
        type_id: field_type::NESTED + field_type::UNBOUNDED_SEQUENCE,
        nested: ty,
    }
}

const DOUBLES: u8 = field_type::DOUBLE + field_type::UNBOUNDED_SEQUENCE;
const STRINGS: u8 = field_type::STRING + field_type::UNBOUNDED_SEQUENCE;

/// `builtin_interfaces/msg/Time`.
pub const TIME: TypeDescription = TypeDescription {
    name: "builtin_interfaces/msg/Time",
    fields: &[
        plain("sec", field_type::INT32),
        plain("nanosec", field_type::UINT32),
    ],
};
/// `builtin_interfaces/msg/Duration`.
pub const DURATION: TypeDescription = TypeDescription {
    name: "builtin_interfaces/msg/Duration",
    fields: &[
        plain("sec", field_type::INT32),
        plain("nanosec", field_type::UINT32),
    ],
};
/// `std_msgs/msg/Header`.
pub const HEADER: TypeDescription = TypeDescription {
    name: "std_msgs/msg/Header",
    fields: &[
        nested("stamp", "builtin_interfaces/msg/Time"),
        plain("frame_id", field_type::STRING),
    ],
};
/// `sensor_msgs/msg/JointState`.
pub const JOINT_STATE: TypeDescription = TypeDescription {
    name: "sensor_msgs/msg/JointState",
    fields: &[
        nested("header", "std_msgs/msg/Header"),
        plain("name", STRINGS),
        plain("position", DOUBLES),
        plain("velocity", DOUBLES),
        plain("effort", DOUBLES),
    ],
};
/// `trajectory_msgs/msg/JointTrajectoryPoint`.
pub const JOINT_TRAJECTORY_POINT: TypeDescription = TypeDescription {
    name: "trajectory_msgs/msg/JointTrajectoryPoint",
    fields: &[
        plain("positions", DOUBLES),
        plain("velocities", DOUBLES),
        plain("accelerations", DOUBLES),
        plain("effort", DOUBLES),
        nested("time_from_start", "builtin_interfaces/msg/Duration"),
    ],
};
/// `trajectory_msgs/msg/JointTrajectory`.
pub const JOINT_TRAJECTORY: TypeDescription = TypeDescription {
    name: "trajectory_msgs/msg/JointTrajectory",
    fields: &[
        nested("header", "std_msgs/msg/Header"),
        plain("joint_names", STRINGS),
        nested_seq("points", "trajectory_msgs/msg/JointTrajectoryPoint"),
    ],
};

/// Every description this module knows, for resolving nested names.
pub const KNOWN: &[TypeDescription] = &[
    TIME,
    DURATION,
    HEADER,
    JOINT_STATE,
    JOINT_TRAJECTORY_POINT,
    JOINT_TRAJECTORY,
];

/// A nested type that [`KNOWN`] does not describe.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("type {0} is referenced but not described")]
pub struct UnknownType(pub String);

fn describe(out: &mut String, d: &TypeDescription) {
    out.push_str("{\"type_name\": ");
    json_string(out, d.name);
    out.push_str(", \"fields\": [");
    for (i, f) in d.fields.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        out.push_str("{\"name\": ");
        json_string(out, f.name);
        out.push_str(&format!(
            ", \"type\": {{\"type_id\": {}, \"capacity\": 0, \"string_capacity\": 0, \"nested_type_name\": ",
            f.type_id
        ));
        json_string(out, f.nested);
        out.push_str("}}");
    }
    out.push_str("]}");
}

/// A JSON string as Python's `json.dumps` writes it with `ensure_ascii`.
fn json_string(out: &mut String, s: &str) {
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_ascii() && !c.is_ascii_control() => out.push(c),
            c => {
                let mut buf = [0u16; 2];
                for unit in c.encode_utf16(&mut buf) {
                    out.push_str(&format!("\\u{unit:04x}"));
                }
            }
        }
    }
    out.push('"');
}

/// The canonical JSON of `ty` with every type it references, transitively.
///
/// # Errors
/// [`UnknownType`] when a nested type is not in `known`.
pub fn canonical_json(
    ty: &TypeDescription,
    known: &[TypeDescription],
) -> Result<String, UnknownType> {
    let mut referenced: Vec<&TypeDescription> = Vec::new();
    let mut pending: Vec<&str> = ty
        .fields
        .iter()
        .map(|f| f.nested)
        .filter(|n| !n.is_empty())
        .collect();
    while let Some(name) = pending.pop() {
        if referenced.iter().any(|d| d.name == name) {
            continue;
        }
        let d = known
            .iter()
            .find(|d| d.name == name)
            .ok_or_else(|| UnknownType(name.to_owned()))?;
        pending.extend(d.fields.iter().map(|f| f.nested).filter(|n| !n.is_empty()));
        referenced.push(d);
    }
    referenced.sort_by_key(|d| d.name);
    let mut out = String::from("{\"type_description\": ");
    describe(&mut out, ty);
    out.push_str(", \"referenced_type_descriptions\": [");
    for (i, d) in referenced.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        describe(&mut out, d);
    }
    out.push_str("]}");
    Ok(out)
}

/// The RIHS01 hash of `ty`: 64 lower-case hex digits.
///
/// # Errors
/// [`UnknownType`] when a nested type is not in `known`.
pub fn type_hash(ty: &TypeDescription, known: &[TypeDescription]) -> Result<String, UnknownType> {
    let digest = Sha256::digest(canonical_json(ty, known)?.as_bytes());
    Ok(digest.iter().map(|b| format!("{b:02x}")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::keys;

    const VECTOR3: TypeDescription = TypeDescription {
        name: "geometry_msgs/msg/Vector3",
        fields: &[
            plain("x", field_type::DOUBLE),
            plain("y", field_type::DOUBLE),
            plain("z", field_type::DOUBLE),
        ],
    };
    const TWIST: TypeDescription = TypeDescription {
        name: "geometry_msgs/msg/Twist",
        fields: &[
            nested("linear", "geometry_msgs/msg/Vector3"),
            nested("angular", "geometry_msgs/msg/Vector3"),
        ],
    };
    const STRING: TypeDescription = TypeDescription {
        name: "std_msgs/msg/String",
        fields: &[plain("data", field_type::STRING)],
    };

    #[test]
    fn computed_hashes_match_the_ones_ros_2_publishes() {
        // ../shared/hardware/ros2-zenoh.md (REP-2011 hashes of ROS 2 Jazzy).
        let known: Vec<TypeDescription> = KNOWN.iter().copied().chain([VECTOR3]).collect();
        for (ty, want) in [
            (
                STRING,
                "df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
            ),
            (
                TWIST,
                "9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
            ),
            (JOINT_STATE, keys::JOINT_STATE.hash),
            (JOINT_TRAJECTORY, keys::JOINT_TRAJECTORY.hash),
        ] {
            assert_eq!(type_hash(&ty, &known).expect("known"), want, "{}", ty.name);
        }
        assert_eq!(
            keys::JOINT_STATE.hash,
            "a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
        );
        assert_eq!(
            keys::JOINT_TRAJECTORY.hash,
            "179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e"
        );
    }

    #[test]
    fn an_undescribed_nested_type_is_an_error() {
        assert_eq!(
            type_hash(&TWIST, KNOWN),
            Err(UnknownType("geometry_msgs/msg/Vector3".into()))
        );
    }
}
