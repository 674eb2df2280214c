"""The mission: the mode state machine (exploring, low battery, seeking, docking, charging,
undocking, human assist, safe stop) and the docking state machine."""
