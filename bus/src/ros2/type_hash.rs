//! REP-2011 type hashes (`RIHS01_…`), computed as rosidl's
//! `calculate_type_hash` does: the SHA-256 of a canonical JSON type
//! description (the type's fields, then every type it references, sorted by
//! name; default values left out), written like Python's
//! `json.dumps(..., separators=(', ', ': '))`. rmw_zenoh puts the hash in
//! every key and liveliness token, and a subscriber or service ignores a key
//! whose hash differs, so it is computed here from the interface definitions
//! rather than copied, and tested against hashes published by ROS 2 itself.
//!
//! Services and actions get the implicit types rosidl generates for them:
//! a service `pkg/srv/S` is described by the fields `request_message`,
//! `response_message` and `event_message` (`S_Request`, `S_Response`,
//! `S_Event`, the last holding a `service_msgs/msg/ServiceEventInfo` and at
//! most one request and one response); an action `pkg/action/A` adds
//! `A_Goal`, `A_Result`, `A_Feedback`, the services `A_SendGoal` (goal id and
//! goal → accepted and stamp) and `A_GetResult` (goal id → status and result),
//! and the message `A_FeedbackMessage`.

use sha2::{Digest, Sha256};

/// `type_description_interfaces/msg/FieldType` ids.
pub mod field_type {
    /// A nested message.
    pub const NESTED: u8 = 1;
    /// `int8`.
    pub const INT8: u8 = 2;
    /// `uint8` (also what `.msg`'s `char` becomes).
    pub const UINT8: u8 = 3;
    /// `int16`.
    pub const INT16: u8 = 4;
    /// `uint16`.
    pub const UINT16: u8 = 5;
    /// `int32`.
    pub const INT32: u8 = 6;
    /// `uint32`.
    pub const UINT32: u8 = 7;
    /// `int64`.
    pub const INT64: u8 = 8;
    /// `uint64`.
    pub const UINT64: u8 = 9;
    /// `float32`.
    pub const FLOAT: u8 = 10;
    /// `float64`.
    pub const DOUBLE: u8 = 11;
    /// `bool`.
    pub const BOOLEAN: u8 = 15;
    /// `string`.
    pub const STRING: u8 = 17;
    /// Offset of a fixed-size array (`T[N]`) over the element's id.
    pub const ARRAY: u8 = 48;
    /// Offset of a bounded sequence (`T[<=N]`) over the element's id.
    pub const BOUNDED_SEQUENCE: u8 = 96;
    /// Offset of an unbounded sequence (`T[]`) over the element's id.
    pub const UNBOUNDED_SEQUENCE: u8 = 144;
}

/// One field of a type description.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    /// Field name.
    pub name: String,
    /// [`field_type`] id.
    pub type_id: u8,
    /// Array size or sequence bound; 0 when neither.
    pub capacity: u64,
    /// The nested type's name (`pkg/msg/Name`), or `""`.
    pub nested: String,
}

impl Field {
    /// A field of a primitive type.
    #[must_use]
    pub fn plain(name: &str, type_id: u8) -> Self {
        Self {
            name: name.to_owned(),
            type_id,
            capacity: 0,
            nested: String::new(),
        }
    }

    /// A fixed-size array of a primitive type.
    #[must_use]
    pub fn array(name: &str, element: u8, size: u64) -> Self {
        Self {
            capacity: size,
            ..Self::plain(name, element + field_type::ARRAY)
        }
    }

    /// A nested message.
    #[must_use]
    pub fn nested(name: &str, ty: &str) -> Self {
        Self {
            name: name.to_owned(),
            type_id: field_type::NESTED,
            capacity: 0,
            nested: ty.to_owned(),
        }
    }

    /// An unbounded sequence of a nested message.
    #[must_use]
    pub fn nested_seq(name: &str, ty: &str) -> Self {
        Self {
            type_id: field_type::NESTED + field_type::UNBOUNDED_SEQUENCE,
            ..Self::nested(name, ty)
        }
    }

    /// A sequence of at most `bound` nested messages.
    #[must_use]
    pub fn nested_bounded(name: &str, ty: &str, bound: u64) -> Self {
        Self {
            type_id: field_type::NESTED + field_type::BOUNDED_SEQUENCE,
            capacity: bound,
            ..Self::nested(name, ty)
        }
    }
}

/// A type's description: its name and fields.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypeDescription {
    /// `pkg/msg/Name` (or `pkg/srv/…`, `pkg/action/…`).
    pub name: String,
    /// Fields in declaration order.
    pub fields: Vec<Field>,
}

/// A nested type that the [`Registry`] does not describe.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("type {0} is referenced but not described")]
pub struct UnknownType(pub String);

/// Type descriptions by name, with the implicit types of services and actions.
#[derive(Debug, Clone, Default)]
pub struct Registry {
    types: Vec<TypeDescription>,
}

const TIME: &str = "builtin_interfaces/msg/Time";
const UUID: &str = "unique_identifier_msgs/msg/UUID";
/// `std_msgs/msg/Header`, described by [`Registry::builtin`].
pub const HEADER: &str = "std_msgs/msg/Header";

impl Registry {
    /// Describes the message `name`.
    pub fn message(&mut self, name: &str, fields: Vec<Field>) -> &mut Self {
        self.types.retain(|d| d.name != name);
        self.types.push(TypeDescription {
            name: name.to_owned(),
            fields,
        });
        self
    }

    /// Describes the service `name` (`pkg/srv/S` or an action's
    /// `pkg/action/A_SendGoal`) and its request, response and event.
    pub fn service(&mut self, name: &str, request: Vec<Field>, response: Vec<Field>) -> &mut Self {
        let (req, resp, event) = (
            format!("{name}_Request"),
            format!("{name}_Response"),
            format!("{name}_Event"),
        );
        self.message(&req, request);
        self.message(&resp, response);
        self.message(
            &event,
            vec![
                Field::nested("info", "service_msgs/msg/ServiceEventInfo"),
                Field::nested_bounded("request", &req, 1),
                Field::nested_bounded("response", &resp, 1),
            ],
        );
        self.message(
            name,
            vec![
                Field::nested("request_message", &req),
                Field::nested("response_message", &resp),
                Field::nested("event_message", &event),
            ],
        )
    }

    /// Describes the action `name` (`pkg/action/A`) and its implicit types.
    pub fn action(
        &mut self,
        name: &str,
        goal: Vec<Field>,
        result: Vec<Field>,
        feedback: Vec<Field>,
    ) -> &mut Self {
        let goal_ty = format!("{name}_Goal");
        let result_ty = format!("{name}_Result");
        let feedback_ty = format!("{name}_Feedback");
        let (send_goal, get_result, feedback_msg) = (
            format!("{name}_SendGoal"),
            format!("{name}_GetResult"),
            format!("{name}_FeedbackMessage"),
        );
        self.message(&goal_ty, goal);
        self.message(&result_ty, result);
        self.message(&feedback_ty, feedback);
        self.service(
            &send_goal,
            vec![
                Field::nested("goal_id", UUID),
                Field::nested("goal", &goal_ty),
            ],
            vec![
                Field::plain("accepted", field_type::BOOLEAN),
                Field::nested("stamp", TIME),
            ],
        );
        self.service(
            &get_result,
            vec![Field::nested("goal_id", UUID)],
            vec![
                Field::plain("status", field_type::INT8),
                Field::nested("result", &result_ty),
            ],
        );
        self.message(
            &feedback_msg,
            vec![
                Field::nested("goal_id", UUID),
                Field::nested("feedback", &feedback_ty),
            ],
        );
        self.message(
            name,
            vec![
                Field::nested("goal", &goal_ty),
                Field::nested("result", &result_ty),
                Field::nested("feedback", &feedback_ty),
                Field::nested("send_goal_service", &send_goal),
                Field::nested("get_result_service", &get_result),
                Field::nested("feedback_message", &feedback_msg),
            ],
        )
    }

    /// The description of `name`.
    #[must_use]
    pub fn get(&self, name: &str) -> Option<&TypeDescription> {
        self.types.iter().find(|d| d.name == name)
    }

    /// The types every ROS 2 package's messages, services and actions
    /// build on: builtin time and duration, `std_msgs/Header`, and the
    /// plumbing of services and actions (`unique_identifier_msgs`,
    /// `service_msgs`, `action_msgs`). A package's own types are added with
    /// [`Self::message`], [`Self::service`] and [`Self::action`].
    #[must_use]
    pub fn builtin() -> Self {
        use field_type::{INT32, INT64, INT8, STRING, UINT32, UINT8};
        let mut r = Self::default();
        let time = || vec![Field::plain("sec", INT32), Field::plain("nanosec", UINT32)];
        r.message(TIME, time())
            .message("builtin_interfaces/msg/Duration", time())
            .message(
                HEADER,
                vec![
                    Field::nested("stamp", TIME),
                    Field::plain("frame_id", STRING),
                ],
            )
            .message(UUID, vec![Field::array("uuid", UINT8, 16)])
            .message(
                "service_msgs/msg/ServiceEventInfo",
                vec![
                    Field::plain("event_type", UINT8),
                    Field::nested("stamp", TIME),
                    Field::array("client_gid", UINT8, 16),
                    Field::plain("sequence_number", INT64),
                ],
            )
            .message(
                "action_msgs/msg/GoalInfo",
                vec![Field::nested("goal_id", UUID), Field::nested("stamp", TIME)],
            )
            .message(
                "action_msgs/msg/GoalStatus",
                vec![
                    Field::nested("goal_info", "action_msgs/msg/GoalInfo"),
                    Field::plain("status", INT8),
                ],
            )
            .message(
                "action_msgs/msg/GoalStatusArray",
                vec![Field::nested_seq(
                    "status_list",
                    "action_msgs/msg/GoalStatus",
                )],
            );
        r
    }

    /// The canonical JSON of `name` with every type it references,
    /// transitively.
    ///
    /// # Errors
    /// [`UnknownType`] when `name` or a type it references is not described.
    pub fn canonical_json(&self, name: &str) -> Result<String, UnknownType> {
        let ty = self.get(name).ok_or_else(|| UnknownType(name.to_owned()))?;
        let mut referenced: Vec<&TypeDescription> = Vec::new();
        let mut pending: Vec<&str> = ty
            .fields
            .iter()
            .map(|f| f.nested.as_str())
            .filter(|n| !n.is_empty())
            .collect();
        while let Some(name) = pending.pop() {
            if referenced.iter().any(|d| d.name == name) {
                continue;
            }
            let d = self.get(name).ok_or_else(|| UnknownType(name.to_owned()))?;
            pending.extend(
                d.fields
                    .iter()
                    .map(|f| f.nested.as_str())
                    .filter(|n| !n.is_empty()),
            );
            referenced.push(d);
        }
        referenced.sort_by(|a, b| a.name.cmp(&b.name));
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

    /// The RIHS01 hash of `name`: 64 lower-case hex digits.
    ///
    /// # Errors
    /// [`UnknownType`] when `name` or a type it references is not described.
    pub fn type_hash(&self, name: &str) -> Result<String, UnknownType> {
        let digest = Sha256::digest(self.canonical_json(name)?.as_bytes());
        Ok(digest.iter().map(|b| format!("{b:02x}")).collect())
    }
}

fn describe(out: &mut String, d: &TypeDescription) {
    out.push_str("{\"type_name\": ");
    json_string(out, &d.name);
    out.push_str(", \"fields\": [");
    for (i, f) in d.fields.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        out.push_str("{\"name\": ");
        json_string(out, &f.name);
        out.push_str(&format!(
            ", \"type\": {{\"type_id\": {}, \"capacity\": {}, \"string_capacity\": 0, \"nested_type_name\": ",
            f.type_id, f.capacity
        ));
        json_string(out, &f.nested);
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

#[cfg(test)]
mod tests {
    use super::*;
    use field_type::{DOUBLE, INT32, INT64, STRING};

    /// The registry with the types of the published reference hashes.
    fn with_references() -> Registry {
        let mut r = Registry::builtin();
        r.message(
            "geometry_msgs/msg/Vector3",
            vec![
                Field::plain("x", DOUBLE),
                Field::plain("y", DOUBLE),
                Field::plain("z", DOUBLE),
            ],
        )
        .message(
            "geometry_msgs/msg/Twist",
            vec![
                Field::nested("linear", "geometry_msgs/msg/Vector3"),
                Field::nested("angular", "geometry_msgs/msg/Vector3"),
            ],
        )
        .message("std_msgs/msg/String", vec![Field::plain("data", STRING)])
        .service(
            "example_interfaces/srv/AddTwoInts",
            vec![Field::plain("a", INT64), Field::plain("b", INT64)],
            vec![Field::plain("sum", INT64)],
        )
        .service(
            "action_msgs/srv/CancelGoal",
            vec![Field::nested("goal_info", "action_msgs/msg/GoalInfo")],
            vec![
                Field::plain("return_code", field_type::INT8),
                Field::nested_seq("goals_canceling", "action_msgs/msg/GoalInfo"),
            ],
        )
        .action(
            "example_interfaces/action/Fibonacci",
            vec![Field::plain("order", INT32)],
            vec![Field::plain(
                "sequence",
                INT32 + field_type::UNBOUNDED_SEQUENCE,
            )],
            vec![Field::plain(
                "sequence",
                INT32 + field_type::UNBOUNDED_SEQUENCE,
            )],
        );
        r
    }

    #[test]
    fn computed_hashes_match_the_ones_ros_2_publishes() {
        let r = with_references();
        for (ty, want) in [
            // Published RIHS01 hashes (ROS 2 Jazzy's generated type descriptions).
            (
                "std_msgs/msg/String",
                "df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
            ),
            (
                "geometry_msgs/msg/Twist",
                "9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
            ),
            // A service: ros2/rmw_zenoh docs/design.md's `add_two_ints` key.
            (
                "example_interfaces/srv/AddTwoInts",
                "e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a",
            ),
            // An action's implicit types: the golden keys of an independent
            // ROS 2 wire codec's tests (SwiftROS2Wire, ActionWireTests.swift,
            // hashes from rosidl's JSON). That codec keys an action's
            // services by their *request* type and hash; rmw_zenoh keys a
            // service by the service's own (`rmw_service_data.cpp`, and
            // AddTwoInts above), which is what bgbg does. The request
            // hashes still check the implicit fields (goal id, goal).
            (
                "example_interfaces/action/Fibonacci_SendGoal_Request",
                "3d088942b413247db536576f0286768c6be8fcd5d0c9a5d544f359fba090a238",
            ),
            (
                "example_interfaces/action/Fibonacci_GetResult_Request",
                "c8a4f5e7d13b81286ee1043e2ecd084281cecf1ff06aaa799464f5f15479f003",
            ),
            (
                "example_interfaces/action/Fibonacci_FeedbackMessage",
                "c1de71afd52e49a89c53d8262366884185bc0a02f78ce051c4e46b0a7fe59bb2",
            ),
            (
                "action_msgs/srv/CancelGoal_Request",
                "3d3c84653c1f96918086887e1dcb236faec88b81a5b14fd4cf4840065bcdf8af",
            ),
            (
                "action_msgs/msg/GoalStatusArray",
                "6c1684b00f177d37438febe6e709fc4e2b0d4248dca4854946f9ed8b30cda83e",
            ),
        ] {
            assert_eq!(r.type_hash(ty).expect("described"), want, "{ty}");
        }
    }

    #[test]
    fn an_undescribed_nested_type_is_an_error() {
        let mut r = Registry::default();
        r.message(
            "geometry_msgs/msg/Twist",
            vec![Field::nested("linear", "geometry_msgs/msg/Vector3")],
        );
        assert_eq!(
            r.type_hash("geometry_msgs/msg/Twist"),
            Err(UnknownType("geometry_msgs/msg/Vector3".into()))
        );
        assert_eq!(
            r.type_hash("pkg/msg/Nothing"),
            Err(UnknownType("pkg/msg/Nothing".into()))
        );
    }
}
