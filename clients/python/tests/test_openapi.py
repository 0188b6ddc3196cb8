"""The hand-written client against the served OpenAPI document.

For every operation of :data:`pendulab.api.OPERATIONS`: the path and method exist, the
success status, request media type, response media types and query parameters the
client uses are documented, and every field the client reads (:mod:`pendulab.types`,
:class:`pendulab.Analysis`, :data:`pendulab.COLUMNS`) is in the schema, required where
the client relies on it. The stream messages it reads and sends are checked against the
``oneOf`` branches of their schemas.
"""

from __future__ import annotations

import types as pytypes
import typing
from typing import Any, NotRequired, Union, get_args, get_origin, get_type_hints, is_typeddict

import pytest

import pendulab
from pendulab import types as t
from pendulab.api import OPERATIONS

pytestmark = pytest.mark.timeout(30)

REF = "#/components/schemas/"


@pytest.fixture(scope="module")
def doc(lab: pendulab.Lab) -> dict[str, Any]:
    d = lab.openapi()
    assert d["openapi"].startswith("3."), d.get("openapi")
    return d


def resolve(doc: dict[str, Any], schema: dict[str, Any]) -> dict[str, Any]:
    """Follows ``$ref`` and a nullable ``anyOf`` [X, null] to the object schema X."""
    while True:
        if "$ref" in schema:
            schema = doc["components"]["schemas"][schema["$ref"].removeprefix(REF)]
        elif "anyOf" in schema:
            alts = [s for s in schema["anyOf"] if s.get("type") != "null"]
            assert len(alts) == 1, f"not a nullable single schema: {schema}"
            schema = alts[0]
        else:
            return schema


def _inner(ann: Any) -> Any:
    """The TypedDict inside ``X | None``, ``list[X]``, ``NotRequired[X]`` (else ``ann``)."""
    while True:
        origin = get_origin(ann)
        if origin in (Union, pytypes.UnionType):
            args = [a for a in get_args(ann) if a is not type(None)]
            if len(args) != 1:
                return ann
            ann = args[0]
        elif origin in (list, NotRequired, typing.Required):
            ann = get_args(ann)[0]
        else:
            return ann


def typed_problems(doc: dict[str, Any], td: type, schema: dict[str, Any], where: str) -> list[str]:
    """What of TypedDict ``td`` the object ``schema`` does not provide, recursively."""
    schema = resolve(doc, schema)
    if schema.get("type") == "array":
        schema = resolve(doc, schema["items"])
    props: dict[str, Any] = schema.get("properties", {})
    required = set(schema.get("required", []))
    out = []
    hints = get_type_hints(td, include_extras=True)
    for key in td.__required_keys__ | td.__optional_keys__:  # type: ignore[attr-defined]
        if key not in props:
            out.append(f"{where}.{key}: read by the client, not in the schema")
            continue
        if key in td.__required_keys__ and key not in required:  # type: ignore[attr-defined]
            out.append(f"{where}.{key}: the client relies on it, the schema does not require it")
        inner = _inner(hints[key])
        if is_typeddict(inner):
            out += typed_problems(doc, inner, props[key], f"{where}.{key}")
    return out


def response_schema(doc: dict[str, Any], path: str, method: str, status: int, media: str) -> dict[str, Any]:
    return doc["paths"][path][method]["responses"][str(status)]["content"][media]["schema"]


def test_the_checker_fails_on_a_field_the_server_does_not_have(doc: dict[str, Any]) -> None:
    class SessionInfo(typing.TypedDict):
        id: str
        colour: str
        run_id: str

    probs = typed_problems(doc, SessionInfo, {"$ref": REF + "SessionInfo"}, "SessionInfo")
    assert sorted(probs) == [
        "SessionInfo.colour: read by the client, not in the schema",
        "SessionInfo.run_id: the client relies on it, the schema does not require it",
    ]


@pytest.mark.parametrize("name", sorted(OPERATIONS))
def test_every_operation_the_client_uses_is_documented(doc: dict[str, Any], name: str) -> None:
    op = OPERATIONS[name]
    assert op.path in doc["paths"], f"{name}: {op.path} is not in the document"
    method = op.method.lower()
    assert method in doc["paths"][op.path], f"{name}: {op.method} {op.path} is not in the document"
    o = doc["paths"][op.path][method]
    assert str(op.status) in o["responses"], f"{name}: {op.status} not among {sorted(o['responses'])}"
    documented_query = {p["name"] for p in o.get("parameters", []) if p["in"] == "query"}
    assert set(op.query) <= documented_query, f"{name}: {set(op.query) - documented_query} undocumented"
    path_params = {p["name"] for p in o.get("parameters", []) if p["in"] == "path"}
    assert path_params == {seg[1:-1] for seg in op.path.split("/") if seg.startswith("{")}
    if op.body is not None:
        assert op.body in o["requestBody"]["content"], f"{name}: {op.body} not accepted"
    else:
        assert "requestBody" not in o or not o["requestBody"].get("required"), f"{name} needs a body"
    content = o["responses"][str(op.status)].get("content", {})
    for media in op.media:
        assert media in content, f"{name}: {media} not among {sorted(content)}"
    if is_typeddict(op.reads):
        media = op.media[0]
        schema = response_schema(doc, op.path, method, op.status, media)
        target = schema["items"] if schema.get("type") == "array" else schema
        assert target.get("$ref") == REF + op.reads.__name__, (
            f"{name}: answers {schema}, the client reads {op.reads.__name__}"
        )
        assert typed_problems(doc, op.reads, schema, op.reads.__name__) == []


def test_the_analysis_fields_are_the_documents(doc: dict[str, Any]) -> None:
    for name in ("session_analysis", "analysis"):
        op = OPERATIONS[name]
        assert op.reads == "Analysis"
        schema = response_schema(doc, op.path, op.method.lower(), op.status, "application/json")
        assert schema.get("$ref") == REF + "Analysis", f"{name}: answers {schema}"
    a = doc["components"]["schemas"]["Analysis"]
    required, optional = pendulab.Analysis.document_fields()
    assert set(required) <= set(a["required"]), set(required) - set(a["required"])
    assert set(required + optional) <= set(a["properties"]), set(required + optional) - set(a["properties"])


def test_the_sample_columns_read_documented_members(doc: dict[str, Any]) -> None:
    sample = doc["components"]["schemas"]["Sample"]
    for c in pendulab.COLUMNS:
        assert c.member in sample["properties"] and c.member in sample["required"], c
        prop = sample["properties"][c.member]
        if c.index is None:
            assert prop.get("type") in ("number", "integer"), (c, prop)
        else:
            assert prop["type"] == "array" and c.index < prop["maxItems"], (c, prop)
    # Every documented member is somewhere in the table (a new one would be missed).
    assert set(sample["properties"]) == {c.member for c in pendulab.COLUMNS}


def _branch(doc: dict[str, Any], union: str, tag: str) -> dict[str, Any]:
    branches = doc["components"]["schemas"][union]["oneOf"]
    found = [b for b in branches if b.get("properties", {}).get("type", {}).get("const") == tag]
    assert len(found) == 1, f"{union} has no single branch of type {tag!r}"
    return found[0]


@pytest.mark.parametrize("tag", sorted(t.MESSAGES))
def test_the_stream_messages_the_client_reads_are_documented(doc: dict[str, Any], tag: str) -> None:
    td, union = t.MESSAGES[tag]
    assert typed_problems(doc, td, _branch(doc, union, tag), td.__name__) == []


@pytest.mark.parametrize("tag", sorted(t.SENT_MESSAGES))
def test_the_stream_messages_the_client_sends_are_documented(doc: dict[str, Any], tag: str) -> None:
    td = t.SENT_MESSAGES[tag]
    branch = _branch(doc, "ClientMsg", tag)
    assert typed_problems(doc, td, branch, td.__name__) == []
    # And nothing the schema requires is missing from what the client sends.
    assert set(branch.get("required", [])) <= td.__required_keys__  # type: ignore[attr-defined]


def test_the_zenoh_torque_payload_is_documented(doc: dict[str, Any]) -> None:
    assert typed_problems(doc, t.TorqueCmd, {"$ref": REF + "TorqueCmd"}, "TorqueCmd") == []
    assert set(doc["components"]["schemas"]["TorqueCmd"]["required"]) == {"k", "u"}


def test_problem_documents_are_read_as_documented(doc: dict[str, Any]) -> None:
    assert typed_problems(doc, t.Problem, {"$ref": REF + "Problem"}, "Problem") == []
