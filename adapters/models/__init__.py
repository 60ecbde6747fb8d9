"""Model providers for the gateway (``engine.gateway.Provider``).

* ``RuleParser`` / ``parse_instruction`` (offline instruction parser, ``parse_instruction``)
* ``GeometricVerifier`` (offline structured relation verifier, ``verify_relation``, Eq. 5)
* ``LLMVerifier`` / ``LLMParser`` (OpenAI-compatible chat endpoints, stdlib HTTP)

Embedders live in ``adapters.models.embedders`` (imported on demand: MiniLM is heavy).
"""

from adapters.models.geometric import GeometricVerifier
from adapters.models.llm import ChatClient, LLMParser, LLMVerifier
from adapters.models.parser import ParseError, RuleParser, parse_instruction

__all__ = [
    "ChatClient",
    "GeometricVerifier",
    "LLMParser",
    "LLMVerifier",
    "ParseError",
    "RuleParser",
    "parse_instruction",
]
