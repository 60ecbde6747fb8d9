"""Rule-based instruction parser (Eq. 1 tasks) and the RuleParser provider."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adapters.models.parser import ParseError, RuleParser, parse_instruction
from engine.events.types import PREDICATE_ARITY, Clause, TaskSpec
from engine.vocabulary import CATEGORIES, SYNONYMS, UnknownCategory, canonical_category


def test_paper_examples() -> None:
    assert parse_instruction("find a sofa and the bed between a stool and a mirror") == (
        TaskSpec(id="t0", text="find a sofa", target="sofa"),
        TaskSpec(
            id="t1",
            text="the bed between a stool and a mirror",
            target="bed",
            clauses=(Clause(rho="c0", predicate="between", supports=("stool", "mirror")),),
        ),
    )
    (t,) = parse_instruction("the bed between a shelf and a window, and under a painting")
    assert t.target == "bed" and t.clauses == (
        Clause(rho="c0", predicate="between", supports=("shelving", "window")),
        Clause(rho="c1", predicate="under", supports=("painting",)),
    )


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("Go to the TV, then locate two chairs next to a table", [("tv", ()), ("chair", (("next_to", ("table",)),))]),
        ("navigate to the plant that is on top of a bookshelf", [("plant", (("on", ("shelving",)),))]),
        ("find a fire extinguisher box and the bag near a chair", [("fire_extinguisher", ()), ("bag", (("near", ("chair",)),))]),
        ("look for the couch beside the television which is below a picture", [("sofa", (("next_to", ("tv",)), ("under", ("painting",))))]),
        ("find the refrigerator; then the bin close to a sink", [("fridge", ()), ("trash_can", (("near", ("sink",)),))]),
        ("locate the lamp above the nightstand and the rug beneath a table", [("lamp", (("above", ("nightstand",)),)), ("rug", (("under", ("table",)),))]),
    ],
)
def test_phrasings(text: str, expected: list[tuple[str, tuple[tuple[str, tuple[str, ...]], ...]]]) -> None:
    got = parse_instruction(text)
    assert [(t.target, tuple((c.predicate, c.supports) for c in t.clauses)) for t in got] == expected
    assert [t.id for t in got] == [f"t{i}" for i in range(len(expected))]
    for t in got:
        assert [c.rho for c in t.clauses] == [f"c{k}" for k in range(len(t.clauses))]


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("find a unicorn", "unicorn"),
        ("find the bed between a stool", "between"),
        ("find a bed xyzzy", "xyzzy"),
        ("", "empty"),
        ("find the bed near", "end of the instruction"),
    ],
)
def test_parse_errors_name_the_words(text: str, needle: str) -> None:
    with pytest.raises(ParseError, match=needle):
        parse_instruction(text)


def test_vocabulary() -> None:
    assert canonical_category("Shelves") == "shelving"
    assert canonical_category("potted plants") == "plant"
    assert canonical_category("benches") == "bench"
    assert all(v in CATEGORIES for v in SYNONYMS.values())
    with pytest.raises(UnknownCategory, match="dragon"):
        canonical_category("dragon")


def test_rule_parser_provider() -> None:
    p = RuleParser()
    assert p.handles("parse_instruction") and not p.handles("verify_relation")
    ok = p.call("parse_instruction", {"text": "find a sofa"})
    assert ok.ok and ok.payload == {"tasks": [{"id": "t0", "text": "find a sofa", "target": "sofa", "clauses": []}]}
    bad = p.call("parse_instruction", {"text": "find a unicorn"})
    assert not bad.ok and not bad.transport_failure and "unicorn" in (bad.error or "")


def test_parser_reproduces_generated_episodes() -> None:
    episodes = pytest.importorskip("adapters.sim.episodes")
    for suite in episodes.SUITES:
        for m in episodes.generate_suite(suite, 4, 11):
            got = parse_instruction(m.instruction)
            assert [(t.id, t.target, t.clauses) for t in got] == [(t.id, t.target, t.clauses) for t in m.tasks], m.instruction


_TARGETS = st.sampled_from(sorted(CATEGORIES))
_WORDS = {
    "near": ["near", "close to"],
    "next_to": ["next to", "beside"],
    "under": ["under", "beneath"],
    "on": ["on", "on top of"],
    "above": ["above", "over"],
    "between": ["between"],
}


@st.composite
def task_texts(draw: st.DrawFn) -> tuple[str, tuple[str, tuple[tuple[str, tuple[str, ...]], ...]]]:
    target = draw(_TARGETS)
    n = draw(st.integers(0, 2))
    clauses = []
    parts = []
    for _ in range(n):
        pred = draw(st.sampled_from(sorted(PREDICATE_ARITY)))
        sups = tuple(draw(_TARGETS) for _ in range(PREDICATE_ARITY[pred]))
        clauses.append((pred, sups))
        word = draw(st.sampled_from(_WORDS[pred]))
        parts.append(f"{word} " + " and ".join(f"the {s.replace('_', ' ')}" for s in sups))
    text = f"the {target.replace('_', ' ')} " + ", and ".join(parts)
    return text.strip(), (target, tuple(clauses))


@settings(max_examples=80, deadline=None)
@given(st.lists(task_texts(), min_size=1, max_size=3))
def test_roundtrip_property(tasks: list[tuple[str, tuple[str, tuple[tuple[str, tuple[str, ...]], ...]]]]) -> None:
    text = "find " + " and then ".join(t for t, _ in tasks)
    got = parse_instruction(text)
    assert [(t.target, tuple((c.predicate, c.supports) for c in t.clauses)) for t in got] == [e for _, e in tasks]
