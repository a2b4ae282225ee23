#!/usr/bin/env python3
"""Prints docs/API.md's table of data-dependent refusals from src/api/refusals.rs
(the test `every_refusal_is_a_422_of_the_error_table_and_listed_in_api_md`
checks the document names each case and its reason)."""
import re, sys, pathlib
src = pathlib.Path(__file__).resolve().parent.parent / "src/api/refusals.rs"
text = src.read_text()
body = text[text.index("pub const REFUSALS"):]
rows = []
for block in re.findall(r"Refusal \{(.*?)\n    \}", body, re.S):
    name = re.search(r'name: "([^"]+)"', block).group(1)
    m = re.search(r"operations: &\[([^\]]*)\]", block)
    if m is None:  # a named list: `operations: POSES`
        const = re.search(r"operations: (\w+)", block).group(1)
        m = re.search(r"const " + const + r": &\[&str\] = &\[([^\]]*)\]", text)
    ops = re.findall(r'"([^"]+)"', m.group(1))
    code = re.search(r'code: "([^"]+)"', block).group(1)
    why = re.search(r'why: "((?:[^"\\]|\\.)*)"', block).group(1).replace('\\"', '"')
    rows.append(f"| `{name}` | {', '.join(ops)} | `{code}` | {why} |")
print("| case | operations | code | why no schema states it |")
print("|---|---|---|---|")
print("\n".join(rows))
