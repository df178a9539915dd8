"""Request and response bodies of the REST API, a module per area. ORM rows are never returned raw.

The names below are those of the REST API's episodes and runs, as ``askloop.backend.schemas`` has
always given them; the other areas' bodies are read from their modules (``schemas.judging``, ...).
"""

from askloop.backend.schemas.episodes import (
    LINE_BREAKS,
    MAX_STEP_TEXT,
    SPACES,
    STEP_TEXT_PATTERN,
    EpisodeCreated,
    EpisodeIdText,
    EpisodePage,
    EpisodePublic,
    EpisodeSummary,
    Seed,
    StepRequest,
    StepResult,
    TurnPublic,
)
from askloop.backend.schemas.errors import ErrorBody, ErrorItem
from askloop.backend.schemas.llm_calls import (
    MAX_CALLS_PER_TURN,
    MAX_PROMPT_ITEMS,
    MAX_PROMPT_TEXT,
    ChatMessage,
    ImagePart,
    ImageURL,
    LLMCallIn,
    LLMCallPublic,
    TextPart,
    TurnLLMCalls,
)
from askloop.backend.schemas.runs import (
    MAX_RUN_EPISODES,
    AgentSpec,
    ArmRunCreate,
    HouseholdRunCreate,
    RunCreate,
    RunCreated,
    RunProgress,
    RunPublic,
    RunSeed,
    RunSettingsPublic,
)
from askloop.backend.schemas.worlds import ArmEpisodeCreate, EpisodeCreate, HouseholdEpisodeCreate, secret_key

__all__ = [
    "LINE_BREAKS",
    "MAX_CALLS_PER_TURN",
    "MAX_PROMPT_ITEMS",
    "MAX_PROMPT_TEXT",
    "MAX_RUN_EPISODES",
    "MAX_STEP_TEXT",
    "SPACES",
    "STEP_TEXT_PATTERN",
    "AgentSpec",
    "ArmEpisodeCreate",
    "ArmRunCreate",
    "ChatMessage",
    "EpisodeCreate",
    "EpisodeCreated",
    "EpisodeIdText",
    "EpisodePage",
    "EpisodePublic",
    "EpisodeSummary",
    "ErrorBody",
    "ErrorItem",
    "HouseholdEpisodeCreate",
    "HouseholdRunCreate",
    "ImagePart",
    "ImageURL",
    "LLMCallIn",
    "LLMCallPublic",
    "RunCreate",
    "RunCreated",
    "RunProgress",
    "RunPublic",
    "RunSeed",
    "RunSettingsPublic",
    "Seed",
    "StepRequest",
    "StepResult",
    "TextPart",
    "TurnLLMCalls",
    "TurnPublic",
    "secret_key",
]
