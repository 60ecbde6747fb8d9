"""Model providers for the gateway (``engine.gateway.Provider``).

* ``RuleParser`` / ``parse_instruction`` (offline instruction parser, ``parse_instruction``)
* ``GeometricVerifier`` (offline structured relation verifier, ``verify_relation``, Eq. 5)
* ``LLMVerifier`` / ``LLMParser`` / ``LLMPlanner`` (OpenAI-compatible chat endpoints, stdlib HTTP)
* ``StandInPlanner`` (``assign_frontiers``: an offline stand-in for Co-NavGPT's planner, not a model)

Embedders live in ``adapters.models.embedders`` (imported on demand: MiniLM is heavy).
"""

from adapters.models.geometric import GeometricVerifier
from adapters.models.llm import ChatClient, LLMParser, LLMPlanner, LLMVerifier
from adapters.models.parser import ParseError, RuleParser, parse_instruction
from adapters.models.planner import StandInPlanner

__all__ = [
    "ChatClient",
    "GeometricVerifier",
    "LLMParser",
    "LLMPlanner",
    "LLMVerifier",
    "ParseError",
    "RuleParser",
    "StandInPlanner",
    "parse_instruction",
]
