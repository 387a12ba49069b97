"""The user instructions of the alignment (Step I) captioning samples.

LLaVA's 558K alignment set pairs each image with one of a few brief-description instructions;
these are the scene-description counterparts. Sample ``i`` uses instruction ``i mod len``, so
the choice is deterministic and every instruction is equally frequent.
"""

CAPTION_INSTRUCTIONS = (
    "Describe the scene.",
    "Describe the scene briefly.",
    "Give a short description of what the robot sees.",
    "What is in front of the robot?",
    "Summarize the scene in a few words.",
)


def caption_instruction(index: int) -> str:
    return CAPTION_INSTRUCTIONS[index % len(CAPTION_INSTRUCTIONS)]
