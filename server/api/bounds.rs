//! What the OpenAPI document says of the values the server bounds, built from the same
//! constants the handlers check, so that a client (or schemathesis) generating from the
//! document sends what the server takes, and the document cannot drift from the checks.
//!
//! Used through `#[schema(schema_with = …)]` where a derive cannot say it: bounds on an
//! array's items, a text rule as a pattern, a set of names.

use utoipa::openapi::schema::{Array, ArrayBuilder, Object, ObjectBuilder, SchemaType, Type};

use super::sessions::{
    MAX_POSITION_M, MAX_RPY_RAD, MAX_SCENARIO_OFFSET_MM, MAX_SEED, MAX_VEHICLE_ID_CHARS,
};
use crate::bay::CarProfile;
use crate::supervisor::network::MAX_ID_TAG_CHARS;

/// Text the server takes for names and ids: at least one character that is neither white
/// space nor a control character, and no control character anywhere. The classes are
/// spelt out rather than `\s`, whose meaning differs between regex dialects: white space
/// is Unicode's `White_Space` (Rust's `char::is_whitespace`), control characters are
/// `Cc` (`char::is_control`: U+0000–U+001F, U+007F–U+009F).
pub const TEXT_PATTERN: &str = concat!(
    r"^[^\u0000-\u001f\u007f-\u009f]*",
    r"[^\u0000-\u0020\u007f-\u00a0\u1680\u2000-\u200a\u2028\u2029\u202f\u205f\u3000]",
    r"[^\u0000-\u001f\u007f-\u009f]*$"
);

/// Whether `s` is text the server takes, at most `max` characters: [`TEXT_PATTERN`]'s
/// rule, as the handlers check it.
#[must_use]
pub fn text_ok(s: &str, max: usize) -> bool {
    let n = s.chars().count();
    (1..=max).contains(&n) && !s.trim().is_empty() && !s.chars().any(char::is_control)
}

fn text(max: usize, description: &str) -> Object {
    let description =
        format!("{description} (1 to {max} characters, not blank, no control characters).");
    ObjectBuilder::new()
        .schema_type(Type::String)
        .description(Some(description))
        .min_length(Some(1))
        .max_length(Some(max))
        .pattern(Some(TEXT_PATTERN))
        .build()
}

/// `vehicle_id` of a new session.
pub fn vehicle_id() -> Object {
    text(MAX_VEHICLE_ID_CHARS, "The car, as the app names it")
}

/// `id_tag` of a new session (optional).
pub fn id_tag() -> Object {
    let mut o = text(
        MAX_ID_TAG_CHARS,
        "Who charges, for the station's charging network, as an OCPP id tag; left out: \
         the station's default tag. A station without a network stores it and asks no one",
    );
    o.schema_type = nullable(Type::String);
    o
}

/// A parameter set's name.
pub fn set_name() -> Object {
    text(super::params::MAX_NAME_CHARS, "The parameter set's name")
}

/// A new parameter set's name (optional: `PUT /controller/params` selects by id instead).
pub fn set_name_or_null() -> Object {
    let mut o = set_name();
    o.schema_type = nullable(Type::String);
    o
}

fn nullable(t: Type) -> SchemaType {
    SchemaType::from_iter([t, Type::Null])
}

fn numbers(n: usize, max: f64, description: &str, example: serde_json::Value) -> Array {
    let description = format!("{description}, each within ±{max}.");
    ArrayBuilder::new()
        .items(
            ObjectBuilder::new()
                .schema_type(Type::Number)
                .minimum(Some(-max))
                .maximum(Some(max)),
        )
        .min_items(Some(n))
        .max_items(Some(n))
        .description(Some(description))
        .examples([example])
        .build()
}

/// `socket_pose.position_m`.
pub fn position_m() -> Array {
    numbers(
        3,
        MAX_POSITION_M,
        "The socket frame's origin (the socket mouth's centre) in the base frame (m)",
        serde_json::json!([0.8, 0.0, 0.6]),
    )
}

/// `socket_pose.rpy_rad`.
pub fn rpy_rad() -> Array {
    numbers(
        3,
        MAX_RPY_RAD,
        "Roll, pitch, yaw (rad) about the fixed axes x, y, z",
        serde_json::json!([1.571, 0.0, 1.571]),
    )
}

/// `scenario.offset_mm` (optional).
pub fn offset_mm() -> Array {
    let mut a = numbers(
        2,
        MAX_SCENARIO_OFFSET_MM,
        "Lateral error of the estimate, x and y (mm; default [0, 0])",
        serde_json::json!([0.0, 0.0]),
    );
    a.schema_type = nullable(Type::Array);
    a
}

/// `scenario.seed` (optional): up to 2⁵³ − 1, the largest integer a JavaScript number
/// (and so a browser's JSON) holds exactly.
pub fn seed() -> Object {
    ObjectBuilder::new()
        .schema_type(nullable(Type::Integer))
        .description(Some(format!(
            "Seed of the simulated sensor's noise (0 to {MAX_SEED}, 2^53 − 1; default 1)."
        )))
        .minimum(Some(0))
        .maximum(Some(MAX_SEED))
        .build()
}

/// A car profile's name: one of [`CarProfile::PROFILES`].
pub fn car_profile() -> Object {
    ObjectBuilder::new()
        .schema_type(Type::String)
        .description(Some(
            "`compact` (40 kWh, 11 kW, 3 phases), `city` (22 kWh, 3.7 kW, 1 phase), \
             `large` (77 kWh, 11 kW, 3 phases) or `demo` (10 Wh, 11 kW, 3 phases), at 50 %.",
        ))
        .enum_values(Some(CarProfile::PROFILES.iter().map(|(name, _)| *name)))
        .examples(["compact"])
        .build()
}

/// `scenario.car.profile` (optional).
pub fn car_profile_or_null() -> Object {
    let mut o = car_profile();
    o.schema_type = nullable(Type::String);
    o.description = Some("The profile the other fields change (default `demo`).".to_owned());
    if let Some(values) = &mut o.enum_values {
        values.push(serde_json::Value::Null);
    }
    o
}

/// `scenario.car.phases` (optional): 1 or 3.
pub fn phases() -> Object {
    ObjectBuilder::new()
        .schema_type(nullable(Type::Integer))
        .description(Some("1 or 3."))
        .enum_values(Some([
            serde_json::json!(1),
            serde_json::json!(3),
            serde_json::Value::Null,
        ]))
        .build()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_text_pattern_says_what_the_handlers_check() {
        let re = regex::Regex::new(TEXT_PATTERN).expect("the pattern compiles");
        for s in [
            "WVW-ZZZ-1234",
            "a",
            " a ",
            "Ünïcödé",
            "\u{feff}",
            "x\u{3000}",
            "\u{1c}",
            "\u{85}x",
            "",
            " ",
            "\t\n",
            "\u{a0}",
            "\u{2028}",
            "a\u{0}b",
            "a\u{7f}",
            "\u{9f}",
        ] {
            assert_eq!(
                re.is_match(s),
                text_ok(s, usize::MAX),
                "{s:?}: the pattern and the check disagree"
            );
        }
    }
}
