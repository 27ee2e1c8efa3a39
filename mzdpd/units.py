"""Units and physical constants (OpenMM conventions, docs/design.md §1).

Length nm, time ps, mass amu (g/mol), energy kJ/mol, temperature K.
"""

#: Boltzmann constant in kJ/(mol K).
BOLTZMANN_KJ_PER_MOL_K = 0.00831446261815324

#: Unit strings written to H5MD ``unit`` attributes.
LENGTH = "nm"
TIME = "ps"
MASS = "amu"
ENERGY = "kJ mol-1"
VELOCITY = "nm ps-1"
FORCE = "kJ mol-1 nm-1"
TEMPERATURE = "K"
PRESSURE = "kJ mol-1 nm-3"
FRICTION = "amu ps-1"


def kT_to_kelvin(kT: float) -> float:
    """Temperature in K for a thermal energy ``kT`` in kJ/mol: T = kT / k_B."""
    return kT / BOLTZMANN_KJ_PER_MOL_K


def kelvin_to_kT(temperature: float) -> float:
    """Thermal energy k_B T in kJ/mol for a temperature in K."""
    return BOLTZMANN_KJ_PER_MOL_K * temperature
