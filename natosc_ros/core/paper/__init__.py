"""The paper's method: the common-factor searches of section III-C and their oscillations."""
