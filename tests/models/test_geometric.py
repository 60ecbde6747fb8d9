"""The offline structured verifier (Eq. 5) over evidence boxes."""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from adapters.models.geometric import GeometricVerifier, verify
from engine.events.types import Clause, TaskSpec


def row(iid: int, cat: str, box: tuple[float, ...], target: bool = False) -> dict[str, Any]:
    return {"id": iid, "category": cat, "bbox": list(box), "target": target}


def payload(task: TaskSpec, rows: list[dict[str, Any]], target: int = 10) -> dict[str, Any]:
    return {"task": task.model_dump(mode="json"), "target_id": target, "instances": rows, "roi": {}, "aggregated": False}


BETWEEN = TaskSpec(id="t", text="", target="bed", clauses=(Clause(rho="c0", predicate="between", supports=("stool", "mirror")),))
UNDER = TaskSpec(id="t", text="", target="table", clauses=(Clause(rho="k", predicate="under", supports=("lamp",)),))
BED = row(10, "bed", (2.5, 2.4, 0.0, 3.5, 3.6, 0.6), True)
STOOL = row(1, "stool", (0.8, 2.8, 0.0, 1.2, 3.2, 0.45))
MIRROR = row(2, "mirror", (4.8, 2.9, 0.5, 5.2, 3.1, 1.5))
FAR_MIRROR = row(3, "mirror", (9.0, 9.0, 0.5, 9.4, 9.2, 1.5))


def test_between_binds_the_satisfying_pair() -> None:
    out = verify(payload(BETWEEN, [BED, STOOL, FAR_MIRROR, MIRROR]))
    assert out == {"answer": "YES", "target_id": 10, "clauses": [{"rho": "c0", "support_ids": [1, 2], "verdict": "YES"}]}


def test_between_no_when_supports_present_but_relation_fails() -> None:
    out = verify(payload(BETWEEN, [BED, STOOL, FAR_MIRROR]))
    assert out["answer"] == "NO" and out["clauses"][0]["verdict"] == "NO" and out["clauses"][0]["support_ids"] == [1, 3]


def test_missing_support_category_is_uncertain() -> None:
    out = verify(payload(BETWEEN, [BED, STOOL]))
    assert out["answer"] == "UNCERTAIN" and out["clauses"] == [{"rho": "c0", "support_ids": [], "verdict": "UNCERTAIN"}]
    assert verify(payload(BETWEEN, [STOOL, MIRROR]))["answer"] == "UNCERTAIN"  # target not in evidence


def test_vertical_relation_and_multi_clause() -> None:
    table = row(10, "table", (1.0, 1.0, 0.0, 2.0, 2.0, 0.75), True)
    lamp_above = row(4, "lamp", (1.3, 1.3, 1.6, 1.7, 1.7, 2.0))
    assert verify(payload(UNDER, [table, lamp_above]))["answer"] == "YES"
    lamp_floor = row(5, "lamp", (3.0, 3.0, 0.0, 3.3, 3.3, 1.5))
    assert verify(payload(UNDER, [table, lamp_floor]))["answer"] == "NO"
    two = TaskSpec(id="t", text="", target="table", clauses=(*UNDER.clauses, Clause(rho="n", predicate="near", supports=("chair",))))
    out = verify(payload(two, [table, lamp_above]))
    assert out["answer"] == "UNCERTAIN" and [c["verdict"] for c in out["clauses"]] == ["YES", "UNCERTAIN"]


def test_provider_reports_bad_payload_as_answer_error() -> None:
    ans = GeometricVerifier().call("verify_relation", {"task": {"id": "x"}})
    assert not ans.ok and not ans.transport_failure and "bad verify_relation payload" in (ans.error or "")


@settings(max_examples=40, deadline=None)
@given(st.permutations([BED, STOOL, FAR_MIRROR, MIRROR]))
def test_answer_does_not_depend_on_row_order(rows: list[dict[str, Any]]) -> None:
    assert verify(payload(BETWEEN, list(rows)))["clauses"][0]["support_ids"] == [1, 2]
