"""Schemathesis hooks for scripts/schemathesis.sh (loaded with SCHEMATHESIS_HOOKS).

Two things, and nothing else:

1. The document's walk links carry their request bodies in the extension
   `x-recal-request-body` (see `walk_links` in src/api/openapi_extra.rs for
   why not in `requestBody`); when the document is loaded, each is copied
   into its link's `requestBody`, so the stateful phase sends it.

2. Positive-data acceptance (ST202) stays at Schemathesis' default statuses.
   The only schema-valid requests the server may refuse are the 422s no JSON
   Schema can state, because they depend on data the schema does not see
   (the session's robot and method, its samples, what the server holds) or
   on relations between numbers. The served document lists them for each
   operation, in its 422 answer's `x-recal-data-dependent` (src/api/refusals.rs;
   also docs/API.md): the problem's code, a pattern of its field and of its
   detail, and the reason. A failure is dropped only when the operation, the
   code and both patterns match one of those; the list is printed when the
   document loads.
"""

import json
import re
import sys

import schemathesis

LINK_BODY = "x-recal-request-body"
REFUSALS = "x-recal-data-dependent"

# "METHOD path" -> [(code, field pattern, detail pattern, name, why)]
DATA_DEPENDENT = {}


@schemathesis.hook
def before_load_schema(context, raw_schema):
    for path, item in raw_schema.get("paths", {}).items():
        for method, operation in item.items():
            if not isinstance(operation, dict):
                continue
            for status, response in operation.get("responses", {}).items():
                for link in response.get("links", {}).values():
                    if LINK_BODY in link:
                        link["requestBody"] = link[LINK_BODY]
                if status != "422":
                    continue
                for content in response.get("content", {}).values():
                    for r in content.get(REFUSALS, []):
                        DATA_DEPENDENT.setdefault(f"{method.upper()} {path}", []).append(
                            (r["code"], r["field"], r["detail"], r["name"], r["why"])
                        )
    print("schemathesis hooks: the data-dependent 422s dropped (from the document):", file=sys.stderr)
    for op, rows in sorted(DATA_DEPENDENT.items()):
        for code, _field, _detail, name, why in rows:
            print(f"  {op:45} {code:22} {name}: {why}", file=sys.stderr)


def _problem(response):
    try:
        return json.loads(response.content)
    except (ValueError, TypeError, AttributeError):
        return {}


@schemathesis.hook
def filter_failure(context, failure, case, response):
    if getattr(failure, "code", None) != "ST202" or response.status_code != 422:
        return True
    problem = _problem(response)
    code, field, detail = problem.get("code"), problem.get("field") or "", problem.get("detail", "")
    for want_code, want_field, want_detail, _name, _why in DATA_DEPENDENT.get(
        f"{case.operation.method.upper()} {case.operation.path}", []
    ):
        if code == want_code and re.fullmatch(want_field, field) and re.search(want_detail, detail):
            return False
    return True
