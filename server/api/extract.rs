//! Extractors whose rejections are problems that name what is wrong.
//!
//! axum's own `Json` and `Query` answer a bad body with plain text and, for a wrong type
//! deep inside a body, without the field's path. These read the bytes (or the query
//! string) themselves and deserialise through `serde_path_to_error`, so a client learns
//! `socket_pose.position_m[2]: invalid type: string "x", expected f64` with the line and
//! column, as a 400 (not JSON at all) or 422 (valid JSON of the wrong shape or range: a
//! wrong type, a missing or unknown field, an array of the wrong length, a number beyond
//! f64) problem. A query parameter that does not parse as its type, or an unknown one,
//! is a 422 naming it, like a value out of range.

use axum::body::Bytes;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::header;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

use super::error::ApiError;

/// A JSON body, deserialised with the failing field's path in the error.
#[derive(Debug, Clone, Copy, Default)]
pub struct Json<T>(pub T);

/// Parses `bytes` as JSON into `T`: syntax errors are [`ApiError::MalformedJson`], shape
/// errors [`ApiError::InvalidBody`] naming the field.
///
/// # Errors
/// As above.
pub fn from_json_bytes<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value: T = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        json_error(e.inner(), path, is_json(bytes))
    })?;
    // Trailing characters after the value are a syntax error like any other.
    de.end()
        .map_err(|e| json_error(&e, ".".to_owned(), false))?;
    Ok(value)
}

/// Whether `bytes` are one JSON value, whatever its shape. serde_json reports some shape
/// errors as syntax (an array longer than a fixed-size one is "trailing characters"
/// inside it; a number beyond f64, "number out of range"): in valid JSON they are the
/// value's fault, a 422, not the document's.
fn is_json(bytes: &[u8]) -> bool {
    serde_json::from_slice::<serde::de::IgnoredAny>(bytes).is_ok()
}

fn json_error(e: &serde_json::Error, path: String, valid_json: bool) -> ApiError {
    let line = u64::try_from(e.line()).unwrap_or(u64::MAX);
    let column = u64::try_from(e.column()).unwrap_or(u64::MAX);
    let message = strip_position(&e.to_string());
    match e.classify() {
        serde_json::error::Category::Data => ApiError::InvalidBody {
            field: with_missing_field(path, &message),
            message,
            line,
            column,
        },
        serde_json::error::Category::Syntax if valid_json => ApiError::InvalidBody {
            message: if message == "trailing characters" {
                "more elements than the array takes".to_owned()
            } else {
                message
            },
            field: path,
            line,
            column,
        },
        // Syntax, an early end, or a read error (which a slice never has).
        _ => ApiError::MalformedJson {
            field: (path != "." && !path.is_empty()).then_some(path),
            message,
            line,
            column,
        },
    }
}

/// serde reports a missing field at its parent (`.` for the root); name the field
/// itself, which is what a client has to add.
fn with_missing_field(path: String, message: &str) -> String {
    let Some(name) = message
        .strip_prefix("missing field `")
        .and_then(|rest| rest.strip_suffix('`'))
    else {
        return path;
    };
    if path == "." || path.is_empty() {
        name.to_owned()
    } else {
        format!("{path}.{name}")
    }
}

/// serde_json appends " at line L column C"; the problem carries them as members.
fn strip_position(message: &str) -> String {
    message
        .rfind(" at line ")
        .map_or(message, |i| &message[..i])
        .to_owned()
}

fn is_json_content_type(req: &Request) -> bool {
    let Some(value) = req.headers().get(header::CONTENT_TYPE) else {
        return false;
    };
    let Ok(value) = value.to_str() else {
        return false;
    };
    let essence = value.split(';').next().unwrap_or("").trim();
    essence.eq_ignore_ascii_case("application/json")
        || (essence.len() > 5
            && essence[..essence.len() - 5].contains('/')
            && essence.to_ascii_lowercase().ends_with("+json"))
}

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for Json<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        if !is_json_content_type(&req) {
            return Err(ApiError::UnsupportedMediaType);
        }
        let bytes = Bytes::from_request(req, state).await.map_err(|rejection| {
            // The body limit layer makes the body fail with a length error, which axum
            // reports as 413.
            if rejection.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::PayloadTooLarge
            } else {
                ApiError::BadBody(rejection.body_text())
            }
        })?;
        from_json_bytes(&bytes).map(Json)
    }
}

/// A query string, deserialised with the failing parameter's name in the error. Unknown
/// parameters are refused by the target type (`deny_unknown_fields`), so a typo such as
/// `?limt=5` does not silently list 50.
#[derive(Debug, Clone, Copy, Default)]
pub struct Query<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequestParts<S> for Query<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        let query = parts.uri.query().unwrap_or("");
        let de = serde_urlencoded::Deserializer::new(form_urlencoded_parse(query));
        serde_path_to_error::deserialize(de)
            .map(Query)
            .map_err(|e| {
                let field = e.path().to_string();
                ApiError::InvalidQuery {
                    field,
                    message: e.into_inner().to_string(),
                }
            })
    }
}

fn form_urlencoded_parse(query: &str) -> form_urlencoded::Parse<'_> {
    form_urlencoded::parse(query.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Body {
        a: Inner,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        xs: [f64; 3],
    }

    #[test]
    fn names_the_field_of_a_wrong_type() {
        let e = from_json_bytes::<Body>(br#"{"a": {"xs": [1, 2, "x"]}}"#).unwrap_err();
        match e {
            ApiError::InvalidBody { field, line, .. } => {
                assert_eq!(field, "a.xs[2]");
                assert_eq!(line, 1);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn overflow_is_a_shape_error_not_a_panic() {
        // Valid JSON, a number out of f64's range: the value's fault, 422.
        let e = from_json_bytes::<Body>(br#"{"a": {"xs": [1, 2, 1e999]}}"#).unwrap_err();
        assert_eq!(e.status_code(), 422, "{e:?}");
        assert_eq!(e.problem().field.as_deref(), Some("a.xs[2]"), "{e:?}");
    }

    #[test]
    fn a_fixed_array_too_long_is_a_shape_error_naming_it() {
        #[derive(Debug, Deserialize)]
        #[allow(dead_code)]
        struct Fixed {
            p: [f64; 3],
        }
        let e = from_json_bytes::<Fixed>(br#"{"p": [0.8, 0, 0.6, 1]}"#).unwrap_err();
        assert_eq!(e.status_code(), 422, "{e:?}");
        assert!(
            e.problem().field.is_some_and(|f| f.starts_with('p')),
            "{e:?}"
        );
        // Not JSON at all stays a 400.
        let e = from_json_bytes::<Fixed>(br#"{"p": [0.8, 0, 0.6, 1"#).unwrap_err();
        assert_eq!(e.status_code(), 400, "{e:?}");
    }

    #[test]
    fn syntax_is_malformed() {
        let e = from_json_bytes::<Body>(b"{\n\"a\": ").unwrap_err();
        assert!(
            matches!(e, ApiError::MalformedJson { line: 2, .. }),
            "{e:?}"
        );
        let e = from_json_bytes::<Body>(br#"{"a": {"xs": [1, 2, 3]}} x"#).unwrap_err();
        assert!(matches!(e, ApiError::MalformedJson { .. }), "{e:?}");
    }

    #[test]
    fn unknown_field_is_named() {
        let e = from_json_bytes::<Body>(br#"{"a": {"xs": [1, 2, 3], "y": 1}}"#).unwrap_err();
        assert!(
            matches!(&e, ApiError::InvalidBody { field, message, .. } if field == "a.y" && message.contains("unknown field")),
            "{e:?}"
        );
    }
}
