//! What the OpenAPI document needs beyond what utoipa derives from the
//! handlers, added in one pass over the generated document:
//! - the bearer security scheme (every `/v1` operation; `/health` and
//!   `/openapi.json` need no token);
//! - every status an operation can answer, with the problem+json schema:
//!   400 (malformed body or header), 401, 403 (writes, admin routes), 404
//!   (a path id), 408 (`request_timeout`), 413/415/422 (a body), 422 (query
//!   bounds), 503 (`overloaded` with `Retry-After`, or the database);
//! - links from a created session to its measurements, estimate, replan
//!   and itself, from an estimate to replan, and so on, so a stateful tester
//!   can walk a whole session;
//! - links that carry a request body (the thesis grid, its readings, a
//!   replan), so a stateful tester reaches a 2xx estimate and replan;
//! - unique operation ids (utoipa names operations after the handler
//!   function, and `robots::list` and `sessions::list` are both `list`).
//!
//! Done here rather than on each `#[utoipa::path]`, so a new operation gets
//! the same statuses without anyone remembering to list them.

use std::collections::HashMap;

use utoipa::openapi::header::Header;
use utoipa::openapi::link::LinkBuilder;
use utoipa::openapi::path::{Operation, ParameterIn};
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityRequirement, SecurityScheme};
use utoipa::openapi::{
    Content, ObjectBuilder, OpenApi, Ref, RefOr, Response, ResponseBuilder, Type,
};

/// Name of the security scheme.
pub const BEARER: &str = "bearer";

/// The link extension holding the request body a stateful tester sends
/// along a link (see [`walk_links`]).
pub const REQUEST_BODY_EXTENSION: &str = "x-recal-request-body";

/// Completes the generated document (see the module docs).
pub fn complete(doc: &mut OpenApi) {
    security(doc);
    for (path, item) in doc.paths.paths.iter_mut() {
        for (method, op) in operations(item) {
            statuses(path, method, op);
            if !is_v1(path) {
                // `[]`: no token needed, overriding the document's default.
                op.security = Some(Vec::new());
            }
        }
    }
    unique_operation_ids(doc);
    links(doc);
    walk_links(doc);
    generator_friendly_order(doc);
    data_dependent_refusals(doc);
}

/// The extension of a 422 answer listing the refusals no schema can state
/// (see [`super::refusals`]).
pub const REFUSALS_EXTENSION: &str = "x-recal-data-dependent";

/// Each refusal of [`super::refusals::REFUSALS`] as an example of its
/// operations' 422 answer, and listed (code, field and detail patterns,
/// reason) in the answer's [`REFUSALS_EXTENSION`].
fn data_dependent_refusals(doc: &mut OpenApi) {
    use super::refusals::{example, REFUSALS};
    use utoipa::openapi::example::ExampleBuilder;
    for item in doc.paths.paths.values_mut() {
        for (_, op) in operations(item) {
            let Some(id) = op.operation_id.clone() else {
                continue;
            };
            let mine: Vec<_> = REFUSALS
                .iter()
                .filter(|r| r.operations.contains(&id.as_str()))
                .collect();
            if mine.is_empty() {
                continue;
            }
            let Some(RefOr::T(resp)) = op.responses.responses.get_mut("422") else {
                continue;
            };
            let Some(content) = resp.content.get_mut("application/problem+json") else {
                continue;
            };
            let mut listed = Vec::new();
            for r in mine {
                content.examples.insert(
                    r.name.to_string(),
                    RefOr::T(
                        ExampleBuilder::new()
                            .summary(r.why)
                            .value(Some(example(r)))
                            .build(),
                    ),
                );
                listed.push(serde_json::json!({
                    "name": r.name, "code": r.code, "field": r.field, "detail": r.detail, "why": r.why,
                }));
            }
            content
                .extensions
                .get_or_insert_with(Default::default)
                .insert(REFUSALS_EXTENSION.into(), serde_json::Value::Array(listed));
        }
    }
}

/// Puts the DH parameter `d` last among the members of `JointDto`'s
/// schema. Member order means nothing to JSON Schema (answers keep their
/// own order), but openapi-python-client 0.29.1 names the dictionary it
/// reads a model from `d` and assigns each member to a local variable of
/// the member's name, in the schema's order: a member `d` read before the
/// others overwrites the dictionary and every later read fails
/// (`AttributeError: 'float' object has no attribute 'pop'`). Read last,
/// it overwrites nothing still needed. `scripts/generated_client.sh`
/// builds that client from the served document and runs a whole session
/// through it, so a change that brings the failure back fails CI.
fn generator_friendly_order(doc: &mut OpenApi) {
    use utoipa::openapi::schema::Schema;
    let Some(components) = doc.components.as_mut() else {
        return;
    };
    if let Some(RefOr::T(Schema::Object(joint))) = components.schemas.get_mut("JointDto") {
        if let Some(d) = joint.properties.shift_remove("d") {
            joint.properties.insert("d".to_string(), d);
        }
    }
}

fn is_v1(path: &str) -> bool {
    path == "/v1" || path.starts_with("/v1/")
}

/// The operations of a path item with their method.
fn operations(item: &mut utoipa::openapi::PathItem) -> Vec<(&'static str, &mut Operation)> {
    let mut out = Vec::new();
    for (m, op) in [
        ("get", item.get.as_mut()),
        ("put", item.put.as_mut()),
        ("post", item.post.as_mut()),
        ("delete", item.delete.as_mut()),
        ("patch", item.patch.as_mut()),
    ] {
        if let Some(op) = op {
            out.push((m, op));
        }
    }
    out
}

fn security(doc: &mut OpenApi) {
    let components = doc.components.get_or_insert_with(Default::default);
    components.security_schemes.insert(
        BEARER.to_string(),
        SecurityScheme::Http(
            HttpBuilder::new()
                .scheme(HttpAuthScheme::Bearer)
                .description(Some(
                    "A cell token (`rcl_…`, from POST /v1/cells/{id}/tokens) or the admin token. \
                     Needed only when the service runs with an admin token (RECAL_ADMIN_TOKEN); \
                     open mode serves loopback only.",
                ))
                .build(),
        ),
    );
    doc.security = Some(vec![SecurityRequirement::new(BEARER, Vec::<String>::new())]);
}

fn problem(description: &str) -> ResponseBuilder {
    ResponseBuilder::new().description(description).content(
        "application/problem+json",
        Content::new(Some(RefOr::Ref(Ref::from_schema_name("Problem")))),
    )
}

fn header(t: Type, description: &str) -> Header {
    let mut h = Header::new(ObjectBuilder::new().schema_type(t));
    h.description = Some(description.to_string());
    h
}

fn string_header(description: &str) -> Header {
    header(Type::String, description)
}

fn integer_header(description: &str) -> Header {
    header(Type::Integer, description)
}

fn add(op: &mut Operation, status: &str, response: Response) {
    op.responses
        .responses
        .entry(status.to_string())
        .or_insert(RefOr::T(response));
}

/// Operations a read token may call although they are POSTs: computations
/// that store nothing (as in `auth`).
fn is_pure_computation(path: &str) -> bool {
    path.starts_with("/v1/kinematics/")
        || path.starts_with("/v1/cameras/")
        || path.starts_with("/v1/trajectories")
}

/// What `Idempotency-Key` accepts (`extract::parse_idempotency_key`): a
/// bare token of printable ASCII without space, quote or backslash, or a
/// quoted string with `\"` and `\\` escapes; 1 to 255 characters.
pub const IDEMPOTENCY_KEY_PATTERN: &str =
    r#"^(?:[!#-\[\]-~]{1,255}|"(?:[ !#-\[\]-~]|\\["\\]){1,255}")$"#;

fn header_schemas(op: &mut Operation) {
    for p in op.parameters.iter_mut().flatten() {
        if matches!(p.parameter_in, ParameterIn::Header)
            && p.name.eq_ignore_ascii_case("Idempotency-Key")
        {
            p.schema = Some(RefOr::T(
                ObjectBuilder::new()
                    .schema_type(Type::String)
                    .min_length(Some(1))
                    .max_length(Some(257))
                    .pattern(Some(IDEMPOTENCY_KEY_PATTERN))
                    .into(),
            ));
        }
    }
}

fn statuses(path: &str, method: &str, op: &mut Operation) {
    header_schemas(op);
    let has_body = op.request_body.is_some();
    let params = op.parameters.as_deref().unwrap_or(&[]);
    let has_query = params
        .iter()
        .any(|p| matches!(p.parameter_in, ParameterIn::Query));
    let has_header = params
        .iter()
        .any(|p| matches!(p.parameter_in, ParameterIn::Header));
    let write = method != "get" && !is_pure_computation(path);
    if has_body || has_header {
        add(
            op,
            "400",
            problem("Malformed JSON (`malformed_json`) or header (`invalid_header`)").build(),
        );
    }
    if is_v1(path) {
        add(
            op,
            "401",
            problem(
                "Auth is on and the bearer token is missing, unknown or revoked (`unauthorized`)",
            )
            .header(
                "WWW-Authenticate",
                string_header("`Bearer realm=\"recal\"` (RFC 6750)"),
            )
            .build(),
        );
        if write || path.starts_with("/v1/cells") {
            add(
                op,
                "403",
                problem("A read token on a write, or a cell token on an admin route (`forbidden`)")
                    .build(),
            );
        }
    }
    if path.contains('{') {
        add(
            op,
            "404",
            problem("No such resource, or one of another cell (`not_found`)").build(),
        );
    }
    add(
        op,
        "408",
        problem("The request took longer than RECAL_REQUEST_TIMEOUT (`request_timeout`)").build(),
    );
    if has_body {
        add(
            op,
            "413",
            problem("The body is over RECAL_MAX_BODY_BYTES (`payload_too_large`)").build(),
        );
        add(
            op,
            "415",
            problem("The body is not `application/json` (`unsupported_media_type`)").build(),
        );
    }
    if has_body || has_query {
        add(
            op,
            "422",
            problem("A field is out of its domain or unknown (`invalid_input`, `field` names it)")
                .build(),
        );
    }
    let shed = if path.ends_with("/measurements") {
        "The line of uploads waiting for a turn is full"
    } else {
        "The CPU queue is full"
    };
    add(
        op,
        "503",
        problem(&format!("{shed} (`overloaded`), or the database cannot be reached (`database_unavailable`); retry after `Retry-After` s"))
            .header("Retry-After", integer_header("Seconds to wait before retrying"))
            .build(),
    );
}

fn unique_operation_ids(doc: &mut OpenApi) {
    let mut counts: HashMap<String, usize> = HashMap::new();
    for item in doc.paths.paths.values_mut() {
        for (_, op) in operations(item) {
            if let Some(id) = &op.operation_id {
                *counts.entry(id.clone()).or_default() += 1;
            }
        }
    }
    for item in doc.paths.paths.values_mut() {
        for (_, op) in operations(item) {
            let Some(id) = op.operation_id.clone() else {
                continue;
            };
            if counts.get(&id).copied().unwrap_or(0) > 1 {
                let tag = op
                    .tags
                    .as_ref()
                    .and_then(|t| t.first().cloned())
                    .unwrap_or_else(|| "op".into());
                op.operation_id = Some(format!("{tag}_{id}"));
            }
        }
    }
}

/// The operation id of `method path`, if the document has it.
fn operation_id(doc: &OpenApi, path: &str, method: &str) -> Option<String> {
    let item = doc.paths.paths.get(path)?;
    let op = match method {
        "get" => item.get.as_ref(),
        "post" => item.post.as_ref(),
        "put" => item.put.as_ref(),
        "delete" => item.delete.as_ref(),
        "patch" => item.patch.as_ref(),
        _ => None,
    }?;
    op.operation_id.clone()
}

/// A link: name, target `method path`, parameters (name → runtime
/// expression).
type LinkSpec = (
    &'static str,
    &'static str,
    &'static str,
    &'static [(&'static str, &'static str)],
);

/// Link parameters: name → runtime expression.
type LinkParams = &'static [(&'static str, &'static str)];

const FROM_BODY_ID: &[(&str, &str)] = &[("id", "$response.body#/id")];
const SAME_SESSION: &[(&str, &str)] = &[("id", "$request.path.id")];

/// (source `method path`, status) → links.
fn link_table() -> Vec<(&'static str, &'static str, &'static str, Vec<LinkSpec>)> {
    vec![
        (
            "post",
            "/v1/sessions",
            "201",
            vec![
                ("GetSession", "get", "/v1/sessions/{id}", FROM_BODY_ID),
                (
                    "AddMeasurements",
                    "post",
                    "/v1/sessions/{id}/measurements",
                    FROM_BODY_ID,
                ),
                // Nothing that needs measurements: a new session has none
                // (an estimate could only be 422, a replan 409 or, for an
                // `estimate` id in its body, a 404 a stateful tester takes
                // for the session's), and each link here is a step it may
                // spend instead of adding them. Points, estimates and
                // advice are linked from the measurements and the estimate.
            ],
        ),
        (
            "post",
            "/v1/sessions/{id}/measurements",
            "201",
            vec![
                (
                    "Estimate",
                    "post",
                    "/v1/sessions/{id}/estimate",
                    SAME_SESSION,
                ),
                (
                    "AddMoreMeasurements",
                    "post",
                    "/v1/sessions/{id}/measurements",
                    SAME_SESSION,
                ),
                (
                    "ListPoints",
                    "get",
                    "/v1/sessions/{id}/points",
                    SAME_SESSION,
                ),
            ],
        ),
        (
            "post",
            "/v1/sessions/{id}/estimate",
            "200",
            vec![
                ("Replan", "post", "/v1/sessions/{id}/replan", SAME_SESSION),
                (
                    "ListEstimates",
                    "get",
                    "/v1/sessions/{id}/estimates",
                    SAME_SESSION,
                ),
                (
                    "GetEstimate",
                    "get",
                    "/v1/sessions/{id}/estimates/{estimate_id}",
                    &[
                        ("id", "$request.path.id"),
                        ("estimate_id", "$response.body#/id"),
                    ],
                ),
                (
                    "ExportEstimate",
                    "get",
                    "/v1/sessions/{id}/estimates/{estimate_id}/export",
                    &[
                        ("id", "$request.path.id"),
                        ("estimate_id", "$response.body#/id"),
                    ],
                ),
                ("Advice", "post", "/v1/sessions/{id}/advice", SAME_SESSION),
            ],
        ),
        (
            "post",
            "/v1/sessions/{id}/replan",
            "200",
            vec![
                (
                    "GetReplan",
                    "get",
                    "/v1/sessions/{id}/replans/{replan_id}",
                    &[
                        ("id", "$request.path.id"),
                        ("replan_id", "$response.body#/id"),
                    ],
                ),
                (
                    "ExportReplan",
                    "get",
                    "/v1/sessions/{id}/replans/{replan_id}/export",
                    &[
                        ("id", "$request.path.id"),
                        ("replan_id", "$response.body#/id"),
                    ],
                ),
                ("GetSession", "get", "/v1/sessions/{id}", SAME_SESSION),
            ],
        ),
        (
            "post",
            "/v1/robots",
            "201",
            vec![("GetRobot", "get", "/v1/robots/{id}", FROM_BODY_ID)],
        ),
        (
            "post",
            "/v1/cells",
            "201",
            vec![("CreateToken", "post", "/v1/cells/{id}/tokens", FROM_BODY_ID)],
        ),
        (
            "post",
            "/v1/cells/{id}/tokens",
            "201",
            vec![(
                "RevokeToken",
                "delete",
                "/v1/cells/{id}/tokens/{token_id}",
                &[
                    ("id", "$request.path.id"),
                    ("token_id", "$response.body#/id"),
                ],
            )],
        ),
    ]
}

/// A link with its target's operation id: name, id, parameters.
type ResolvedLink = (
    &'static str,
    String,
    &'static [(&'static str, &'static str)],
);

fn links(doc: &mut OpenApi) {
    for (method, path, status, specs) in link_table() {
        let resolved: Vec<ResolvedLink> = specs
            .iter()
            .filter_map(|(name, m, p, params)| {
                operation_id(doc, p, m).map(|id| (*name, id, *params))
            })
            .collect();
        let Some(item) = doc.paths.paths.get_mut(path) else {
            continue;
        };
        let op = match method {
            "post" => item.post.as_mut(),
            "get" => item.get.as_mut(),
            _ => None,
        };
        let Some(op) = op else { continue };
        let Some(RefOr::T(resp)) = op.responses.responses.get_mut(status) else {
            continue;
        };
        for (name, id, params) in resolved {
            let mut link = LinkBuilder::new().operation_id(id);
            for (k, v) in params {
                link = link.parameter(*k, *v);
            }
            resp.links.insert(name.to_string(), RefOr::T(link.build()));
        }
    }
}

/// A link that carries a body: source method, path and status, name,
/// target method and path, parameters, body.
type BodyLink = (
    &'static str,
    &'static str,
    &'static str,
    &'static str,
    &'static str,
    &'static str,
    LinkParams,
    serde_json::Value,
);

/// Links that carry their target's request body (replacing the links of
/// the same name in [`link_table`]): from the robot list to a session on
/// the thesis grid (`data/zebra_zero.json`), from a created session to the
/// readings of the robot touching the grid from E_b1, from readings to an
/// estimate with the defaults and from an estimate to a replan (the
/// [`ReplanRequest`](super::motion::ReplanRequest) example).
/// Random bodies never make a valid calibration; with these a stateful
/// tester walks a whole session to a 200 estimate and replan.
///
/// The body is the link's [`REQUEST_BODY_EXTENSION`], not its
/// `requestBody`: OpenAPI allows any value there, but the parser of
/// openapi-generator (swagger-parser) reads a link's `requestBody` as a
/// string only and refuses the document otherwise, and the one string a
/// stateful tester turns into an object is a runtime expression into the
/// source operation's request or response, none of which holds the
/// thesis grid, its readings or a trajectory. So the document carries the
/// bodies in the extension, which every validator ignores, and the
/// stateful run (`scripts/schemathesis_hooks.py`) copies each into its
/// link's `requestBody` when it loads the document.
/// `x-schemathesis: {"merge_body": false}` asks Schemathesis to send the
/// body as given instead of merging it into a generated one.
fn walk_links(doc: &mut OpenApi) {
    use serde_json::{json, Value};
    let thesis: Value = match serde_json::from_str(crate::session::THESIS_JSON) {
        Ok(v) => v,
        Err(_) => return,
    };
    let samples: Vec<Value> = thesis["joints_current"]
        .as_array()
        .map(|rows| {
            rows.iter()
                .enumerate()
                .map(|(i, q)| json!({"point": i, "joints": q}))
                .collect()
        })
        .unwrap_or_default();
    let session = json!({"robot": crate::app::robots::ZEBRA_ZERO, "method": "internal",
                         "label": "thesis grid", "grid": thesis["grid"]});
    let readings = json!({"frame": "current", "samples": samples});
    let replan = json!({"trajectory": {"dt": 0.01, "joints": [[0, 0.5, -0.5, 0, 0, 0], [0.01, 0.5, -0.5, 0, 0, 0]]},
                        "gain": 50.0});
    let table: [BodyLink; 4] = [
        (
            "get",
            "/v1/robots",
            "200",
            "StartThesisSession",
            "post",
            "/v1/sessions",
            &[],
            session,
        ),
        (
            "post",
            "/v1/sessions",
            "201",
            "AddMeasurements",
            "post",
            "/v1/sessions/{id}/measurements",
            FROM_BODY_ID,
            readings,
        ),
        (
            "post",
            "/v1/sessions/{id}/measurements",
            "201",
            "Estimate",
            "post",
            "/v1/sessions/{id}/estimate",
            SAME_SESSION,
            json!({}),
        ),
        (
            "post",
            "/v1/sessions/{id}/estimate",
            "200",
            "Replan",
            "post",
            "/v1/sessions/{id}/replan",
            SAME_SESSION,
            replan,
        ),
    ];
    for (method, path, status, name, target_method, target, params, body) in table {
        let Some(id) = operation_id(doc, target, target_method) else {
            continue;
        };
        let Some(op) = doc.paths.paths.get_mut(path).and_then(|item| match method {
            "post" => item.post.as_mut(),
            "get" => item.get.as_mut(),
            _ => None,
        }) else {
            continue;
        };
        let Some(RefOr::T(resp)) = op.responses.responses.get_mut(status) else {
            continue;
        };
        let mut ext = utoipa::openapi::extensions::Extensions::default();
        ext.insert("x-schemathesis".into(), json!({"merge_body": false}));
        ext.insert(REQUEST_BODY_EXTENSION.into(), body);
        let mut link = LinkBuilder::new().operation_id(id).extensions(Some(ext));
        for (k, v) in params {
            link = link.parameter(*k, *v);
        }
        resp.links.insert(name.to_string(), RefOr::T(link.build()));
    }
}
