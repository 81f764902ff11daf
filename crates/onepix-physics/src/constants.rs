//! Exact SI physical constants (2019 SI redefinition).

/// Elementary charge q \[C\].
pub const ELEMENTARY_CHARGE_C: f64 = 1.602176634e-19;
/// Boltzmann constant k_B \[J/K\].
pub const BOLTZMANN_J_PER_K: f64 = 1.380649e-23;
/// Boltzmann constant k_B \[eV/K\] (k_B / q, used with band gaps in eV, erratum 1).
pub const BOLTZMANN_EV_PER_K: f64 = 8.617333262e-5;
/// Planck constant h \[J s\].
pub const PLANCK_J_S: f64 = 6.62607015e-34;
/// Speed of light in vacuum c \[m/s\].
pub const SPEED_OF_LIGHT_M_PER_S: f64 = 299792458.0;
