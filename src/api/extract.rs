//! Request extractors whose rejections are problem+json: the JSON body
//! (content type, size limit, syntax, and data errors naming the field by
//! its JSON path) and the `Idempotency-Key` header.

use axum::body::Bytes;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::{header, request::Parts};
use serde::de::DeserializeOwned;

use super::error::ApiError;
use super::state::AppState;

/// A JSON body parsed into `T`; every failure is an [`ApiError`].
pub struct ApiJson<T>(pub T);

/// Like [`ApiJson`], but an empty body (with or without a content type)
/// stands for `T::default()`.
pub struct ApiJsonOrEmpty<T>(pub T);

fn is_json(parts_ct: Option<&header::HeaderValue>) -> bool {
    let Some(ct) = parts_ct.and_then(|v| v.to_str().ok()) else {
        return false;
    };
    let mime = ct
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    mime == "application/json" || (mime.starts_with("application/") && mime.ends_with("+json"))
}

async fn body_bytes(req: Request, state: &AppState) -> Result<Bytes, ApiError> {
    // An announced length over the limit is refused before any byte is
    // read (a client waiting on `Expect: 100-continue` then sends none).
    let announced = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if announced.is_some_and(|n| n > state.config.max_body_bytes as u64) {
        return Err(ApiError::PayloadTooLarge {
            limit: state.config.max_body_bytes,
        });
    }
    Bytes::from_request(req, state).await.map_err(|e| {
        if e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::PayloadTooLarge {
                limit: state.config.max_body_bytes,
            }
        } else {
            ApiError::MalformedJson(format!("the body could not be read: {e}"))
        }
    })
}

/// Parses JSON, naming the path of the offending field on data errors.
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value: Result<T, _> = serde_path_to_error::deserialize(&mut de);
    match value {
        Ok(v) => {
            de.end()
                .map_err(|e| ApiError::MalformedJson(format!("invalid JSON: {e}")))?;
            Ok(v)
        }
        Err(err) => {
            let path = err.path().to_string();
            let inner = err.into_inner();
            use serde_json::error::Category;
            // serde_json reports some data errors as syntax (an array longer
            // than a fixed-size one: "trailing characters"); well-formed JSON
            // is never malformed, so those are data errors at their path.
            let category = match inner.classify() {
                Category::Syntax
                    if inner.to_string().starts_with("trailing characters")
                        && serde_json::from_slice::<serde::de::IgnoredAny>(bytes).is_ok() =>
                {
                    Category::Data
                }
                c => c,
            };
            match category {
                Category::Syntax => match non_finite_token(bytes, inner.line(), inner.column()) {
                    // not JSON, but what a client writing NaN or infinity
                    // meant is clear: name the field
                    Some(token) if path != "." => Err(ApiError::invalid(
                        path,
                        format!(
                            "{token} is not a number JSON can carry: every value must be a finite number"
                        ),
                    )),
                    _ => Err(ApiError::MalformedJson(format!("invalid JSON: {inner}"))),
                },
                Category::Eof | Category::Io => {
                    Err(ApiError::MalformedJson(format!("invalid JSON: {inner}")))
                }
                Category::Data => {
                    let field = if path == "." { String::new() } else { path };
                    // serde's message carries " at line L column C": keep it
                    // short and name the field instead.
                    let msg = inner.to_string();
                    let msg = if msg.starts_with("trailing characters") {
                        "has more elements than allowed".to_string()
                    } else {
                        msg
                    };
                    let msg = msg
                        .rsplit_once(" at line ")
                        .map(|(m, _)| m.to_string())
                        .unwrap_or(msg);
                    // The path names a stray member already when the
                    // tracker saw its key; make sure it does
                    // (`camera.pose.quat`).
                    let field = match unknown_field(&msg) {
                        Some(name) if !(field == name || field.ends_with(&format!(".{name}"))) => {
                            super::error::join_field(&field, name)
                        }
                        _ => field,
                    };
                    Err(ApiError::invalid(
                        if field.is_empty() {
                            "body".to_string()
                        } else {
                            field
                        },
                        msg,
                    ))
                }
            }
        }
    }
}

/// The non-finite token (`NaN`, `Infinity`, `-Infinity`, as JavaScript
/// and Python's `json` write them) at a syntax error's position (line and
/// column, 1-based, as serde_json reports them), if one starts there.
fn non_finite_token(bytes: &[u8], line: usize, column: usize) -> Option<&'static str> {
    let mut start = 0;
    if line > 1 {
        let mut seen = 1;
        for (i, b) in bytes.iter().enumerate() {
            if *b == b'\n' {
                seen += 1;
                if seen == line {
                    start = i + 1;
                    break;
                }
            }
        }
    }
    let at = start + column.saturating_sub(1);
    // serde_json points at the token's first byte, or just past a sign
    (at.saturating_sub(2)..=at).find_map(|p| {
        let rest = bytes.get(p..)?;
        ["-Infinity", "Infinity", "NaN"].into_iter().find(|t| {
            rest.starts_with(t.as_bytes())
                && !rest
                    .get(t.len())
                    .is_some_and(|b| b.is_ascii_alphanumeric() || *b == b'_')
        })
    })
}

/// The member named by serde's "unknown field `x`, expected ..." message.
fn unknown_field(msg: &str) -> Option<&str> {
    let rest = msg.strip_prefix("unknown field `")?;
    rest.split_once('`').map(|(name, _)| name)
}

/// Bodies from this size on are parsed on the blocking pool, so that a
/// burst of large uploads does not hold the runtime's threads (and with
/// them `/health`) for milliseconds each.
pub const PARSE_OFF_RUNTIME_BYTES: usize = 64 * 1024;

/// [`parse_json`], on the blocking pool for a large body.
async fn parse_body<T: DeserializeOwned + Send + 'static>(bytes: Bytes) -> Result<T, ApiError> {
    if bytes.len() < PARSE_OFF_RUNTIME_BYTES {
        return parse_json(&bytes);
    }
    tokio::task::spawn_blocking(move || parse_json(&bytes))
        .await
        .map_err(|e| ApiError::Internal(format!("JSON parsing task failed: {e}")))?
}

impl<T: DeserializeOwned + Send + 'static> FromRequest<AppState> for ApiJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &AppState) -> Result<Self, Self::Rejection> {
        if !is_json(req.headers().get(header::CONTENT_TYPE)) {
            return Err(ApiError::UnsupportedMediaType);
        }
        let bytes = body_bytes(req, state).await?;
        parse_body(bytes).await.map(ApiJson)
    }
}

impl<T: DeserializeOwned + Default + Send + 'static> FromRequest<AppState> for ApiJsonOrEmpty<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &AppState) -> Result<Self, Self::Rejection> {
        let json = is_json(req.headers().get(header::CONTENT_TYPE));
        let has_ct = req.headers().contains_key(header::CONTENT_TYPE);
        let bytes = body_bytes(req, state).await?;
        if bytes.iter().all(|b| b.is_ascii_whitespace()) {
            return Ok(ApiJsonOrEmpty(T::default()));
        }
        if has_ct && !json {
            return Err(ApiError::UnsupportedMediaType);
        }
        parse_body(bytes).await.map(ApiJsonOrEmpty)
    }
}

/// Longest accepted `Idempotency-Key`.
pub const MAX_IDEMPOTENCY_KEY: usize = 255;

/// The optional `Idempotency-Key` header: an RFC 8941 structured-field
/// string (`"batch-0001"`, with `\"` and `\\` escapes) or a bare token,
/// at most [`MAX_IDEMPOTENCY_KEY`] characters, printable ASCII.
pub struct IdempotencyKey(pub Option<String>);

/// Parses an `Idempotency-Key` value.
pub fn parse_idempotency_key(raw: &str) -> Result<String, String> {
    let raw = raw.trim_matches(' ');
    let key = if let Some(rest) = raw.strip_prefix('"') {
        let mut out = String::new();
        let mut chars = rest.chars();
        let mut closed = false;
        while let Some(c) = chars.next() {
            match c {
                '\\' => match chars.next() {
                    Some(e @ ('"' | '\\')) => out.push(e),
                    _ => return Err("invalid escape in the quoted string".into()),
                },
                '"' => {
                    closed = true;
                    break;
                }
                c if (' '..='~').contains(&c) => out.push(c),
                _ => return Err("only printable ASCII is allowed".into()),
            }
        }
        if !closed {
            return Err("the quoted string is not closed".into());
        }
        if chars.next().is_some() {
            return Err("unexpected characters after the quoted string".into());
        }
        out
    } else {
        if raw.is_empty() {
            return Err("is empty".into());
        }
        if !raw
            .chars()
            .all(|c| c.is_ascii_graphic() && c != '"' && c != '\\')
        {
            return Err("a bare key must be printable ASCII without spaces, quotes or backslashes (or quote it)".into());
        }
        raw.to_string()
    };
    if key.is_empty() {
        return Err("is empty".into());
    }
    if key.chars().count() > MAX_IDEMPOTENCY_KEY {
        return Err(format!("is longer than {MAX_IDEMPOTENCY_KEY} characters"));
    }
    Ok(key)
}

impl<S: Send + Sync> FromRequestParts<S> for IdempotencyKey {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        let Some(v) = parts.headers.get("idempotency-key") else {
            return Ok(IdempotencyKey(None));
        };
        let invalid = |reason: String| ApiError::InvalidHeader {
            header: "Idempotency-Key".into(),
            reason,
        };
        let s = v
            .to_str()
            .map_err(|_| invalid("only printable ASCII is allowed".into()))?;
        parse_idempotency_key(s)
            .map(|k| IdempotencyKey(Some(k)))
            .map_err(invalid)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn idempotency_keys() {
        assert_eq!(
            parse_idempotency_key("\"batch-0001\"").unwrap(),
            "batch-0001"
        );
        assert_eq!(parse_idempotency_key("batch-0001").unwrap(), "batch-0001");
        assert_eq!(parse_idempotency_key("\"a \\\"b\\\"\"").unwrap(), "a \"b\"");
        assert!(parse_idempotency_key("\"open").is_err());
        assert!(parse_idempotency_key("\"\"").is_err());
        assert!(parse_idempotency_key("").is_err());
        assert!(parse_idempotency_key("has space").is_err());
        assert!(parse_idempotency_key(&"k".repeat(256)).is_err());
        assert!(parse_idempotency_key(&"k".repeat(255)).is_ok());
    }

    #[test]
    fn json_errors_name_the_field() {
        #[derive(serde::Deserialize, Debug)]
        #[allow(dead_code)]
        struct Inner {
            joints: Vec<f64>,
        }
        #[derive(serde::Deserialize, Debug)]
        #[allow(dead_code)]
        struct Outer {
            samples: Vec<Inner>,
        }
        let e = parse_json::<Outer>(br#"{"samples": [{"joints": [1]}, {"joints": ["x"]}]}"#)
            .unwrap_err();
        match e {
            ApiError::Invalid { field, .. } => assert_eq!(field, "samples[1].joints[0]"),
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            parse_json::<Outer>(b"{\"samples\": ["),
            Err(ApiError::MalformedJson(_))
        ));
        // NaN and infinities, as JavaScript and Python write them: named
        for (body, want) in [
            (
                &br#"{"samples": [{"joints": [1, NaN]}]}"#[..],
                "samples[0].joints[1]",
            ),
            (
                &b"{\"samples\": [{\"joints\": [1]},\n {\"joints\": [Infinity]}]}"[..],
                "samples[1].joints[0]",
            ),
            (
                &br#"{"samples": [{"joints": [-Infinity, 2]}]}"#[..],
                "samples[0].joints[0]",
            ),
        ] {
            match parse_json::<Outer>(body) {
                Err(ApiError::Invalid { field, reason }) => {
                    assert_eq!(field, want, "{reason}");
                    assert!(reason.contains("finite"), "{reason}");
                }
                other => panic!("{}: {other:?}", String::from_utf8_lossy(body)),
            }
        }
        // other syntax errors stay malformed
        for body in [
            &br#"{"samples": [{"joints": [1, Nope]}]}"#[..],
            br#"{"samples": [{"joints": [1,]}]}"#,
            br#"{"samples": [{"joints": [1, NaNo]}]}"#,
            b"NaN",
        ] {
            assert!(
                matches!(parse_json::<Outer>(body), Err(ApiError::MalformedJson(_))),
                "{}",
                String::from_utf8_lossy(body)
            );
        }
    }

    #[test]
    fn stray_members_are_named_by_their_path() {
        #[derive(serde::Deserialize, Debug)]
        #[serde(deny_unknown_fields)]
        #[allow(dead_code)]
        struct Inner {
            joints: Vec<f64>,
        }
        #[derive(serde::Deserialize, Debug)]
        #[serde(deny_unknown_fields)]
        #[allow(dead_code)]
        struct Outer {
            samples: Vec<Inner>,
        }
        let e = parse_json::<Outer>(
            br#"{"samples": [{"joints": [1]}, {"joints": [2], "jonts": [3]}]}"#,
        )
        .unwrap_err();
        match e {
            ApiError::Invalid { field, reason } => {
                assert_eq!(field, "samples[1].jonts");
                assert!(reason.contains("unknown field"), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        #[derive(serde::Deserialize, Debug)]
        #[allow(dead_code)]
        struct Fixed {
            p: [f64; 3],
        }
        let e = parse_json::<Fixed>(br#"{"p": [1, 2, 3, 4]}"#).unwrap_err();
        assert!(
            matches!(e, ApiError::Invalid { ref field, .. } if field == "p"),
            "{e:?}"
        );
        let e = parse_json::<Outer>(br#"{"samples": [], "bogus": 1}"#).unwrap_err();
        assert!(
            matches!(e, ApiError::Invalid { ref field, .. } if field == "bogus"),
            "{e:?}"
        );
    }
}

/// `deserialize_with` for an optional request object: only a JSON object
/// (or `null`) is taken. serde's derived structs also accept an array of
/// their fields in order, which a closed request object must refuse.
pub fn object_only<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: serde::Deserialize<'de>,
{
    use std::marker::PhantomData;

    struct Object<T>(PhantomData<T>);
    impl<'de, T: serde::Deserialize<'de>> serde::de::Visitor<'de> for Object<T> {
        type Value = T;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a JSON object")
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<T, A::Error> {
            T::deserialize(serde::de::value::MapAccessDeserializer::new(map))
        }
    }

    struct Nullable<T>(PhantomData<T>);
    impl<'de, T: serde::Deserialize<'de>> serde::de::Visitor<'de> for Nullable<T> {
        type Value = Option<T>;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a JSON object or null")
        }
        fn visit_none<E: serde::de::Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_unit<E: serde::de::Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_some<D2: serde::Deserializer<'de>>(self, d: D2) -> Result<Self::Value, D2::Error> {
            d.deserialize_map(Object(PhantomData)).map(Some)
        }
    }

    d.deserialize_option(Nullable(PhantomData))
}

#[cfg(test)]
mod object_only_tests {
    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Inner {
        #[serde(default)]
        a: Option<f64>,
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Outer {
        #[serde(default, deserialize_with = "super::object_only")]
        inner: Option<Inner>,
    }

    #[test]
    fn takes_objects_and_null_refuses_arrays_and_names_stray_members() {
        let o: Outer = super::parse_json(br#"{"inner": {"a": 1.5}}"#).unwrap();
        assert_eq!(o.inner.unwrap().a, Some(1.5));
        let o: Outer = super::parse_json(br#"{"inner": null}"#).unwrap();
        assert!(o.inner.is_none());
        let o: Outer = super::parse_json(br#"{}"#).unwrap();
        assert!(o.inner.is_none());
        let e = super::parse_json::<Outer>(br#"{"inner": [null]}"#).unwrap_err();
        assert!(e.to_string().contains("inner"), "{e}");
        let e = super::parse_json::<Outer>(br#"{"inner": {"b": 1}}"#).unwrap_err();
        assert!(e.to_string().contains("inner.b"), "{e}");
    }
}
