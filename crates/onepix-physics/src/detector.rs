//! Detector descriptions (Table 2) as data, and their temperature-dependent currents (Eqs. 4, 10).

use serde::{Deserialize, Serialize};

use crate::constants::{BOLTZMANN_EV_PER_K, BOLTZMANN_J_PER_K, ELEMENTARY_CHARGE_C};
use crate::material::{bandgap_ev, non_negative};
use crate::{Material, PhysicsError, ResponsivityTable};

/// The temperature at which Table 2 gives the saturation current, and which calibrates C_n·A_P \[K\].
pub const REFERENCE_TEMPERATURE_K: f64 = 298.0;

const BUILTIN_NAMES: &[&str] = &["det36a", "det10c"];
const DET36A_CSV: &str = include_str!("data/det36a_responsivity.csv");
const DET10C_CSV: &str = include_str!("data/det10c_responsivity.csv");

/// A photodiode: Table 2's parameters plus its responsivity curve. All SI.
///
/// Serde form = the TOML file format with an inline `responsivity = [[λ_m, A/W], ...]`
/// table (see `src/data/det36a.toml`); deserialising validates. Files that use
/// `responsivity_csv` go through [`DetectorSpec::from_toml_str`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "DetectorFile")]
pub struct DetectorSpec {
    /// Display name, e.g. `DET36A`.
    pub name: String,
    /// Semiconductor (sets E_g(T)).
    pub material: Material,
    /// Active area A_P \[m²\] (informational: C_n·A_P is calibrated from the saturation current).
    pub active_area_m2: f64,
    /// Lower end of the usable wavelength range \[m\].
    pub wavelength_min_m: f64,
    /// Upper end of the usable wavelength range \[m\].
    pub wavelength_max_m: f64,
    /// 10–90 % rise time t_r \[s\].
    pub rise_time_s: f64,
    /// Noise bandwidth B \[Hz\] (erratum 6: 25 MHz DET36A, 35 MHz DET10C, = 0.35/t_r).
    pub bandwidth_hz: f64,
    /// Magnitude of the reverse bias, ≥ 0 \[V\] (erratum 4: V_A = −reverse_bias_v).
    pub reverse_bias_v: f64,
    /// Saturation current I_s at 298 K \[A\] (Table 2); calibrates C_n·A_P (erratum 5).
    pub saturation_current_298k_a: f64,
    /// Shunt resistance R_sh \[Ω\].
    pub shunt_resistance_ohm: f64,
    /// Data-sheet noise-equivalent power at the peak wavelength \[W/√Hz\] (informational).
    pub nep_w_per_sqrt_hz: f64,
    /// Linear-range limit of the photocurrent if known \[A\]; `None` = unlimited.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_photocurrent_a: Option<f64>,
    /// Responsivity curve R(λ).
    pub responsivity: ResponsivityTable,
}

/// The detector file as written: exactly one of `responsivity` / `responsivity_csv`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DetectorFile {
    name: String,
    material: Material,
    active_area_m2: f64,
    wavelength_min_m: f64,
    wavelength_max_m: f64,
    rise_time_s: f64,
    bandwidth_hz: f64,
    reverse_bias_v: f64,
    saturation_current_298k_a: f64,
    shunt_resistance_ohm: f64,
    nep_w_per_sqrt_hz: f64,
    #[serde(default)]
    max_photocurrent_a: Option<f64>,
    #[serde(default)]
    responsivity: Option<ResponsivityTable>,
    #[serde(default)]
    responsivity_csv: Option<String>,
}

impl DetectorFile {
    fn into_spec(
        self,
        read_csv: &mut dyn FnMut(&str) -> Result<String, String>,
    ) -> Result<DetectorSpec, PhysicsError> {
        let responsivity = match (self.responsivity, self.responsivity_csv) {
            (Some(table), None) => table,
            (None, Some(path)) => {
                let text = read_csv(&path).map_err(|detail| PhysicsError::ReadFailed {
                    path: path.clone(),
                    detail,
                })?;
                ResponsivityTable::from_csv(&text).map_err(|e| match e {
                    PhysicsError::Parse { detail, .. } => PhysicsError::Parse {
                        what: format!("responsivity CSV `{path}`"),
                        detail,
                    },
                    other => other,
                })?
            }
            (Some(_), Some(_)) => {
                return Err(PhysicsError::Invalid {
                    field: "responsivity".into(),
                    detail: "give either `responsivity` or `responsivity_csv`, not both".into(),
                })
            }
            (None, None) => {
                return Err(PhysicsError::Invalid {
                    field: "responsivity".into(),
                    detail: "missing: give `responsivity = [[wavelength_m, a_per_w], ...]` or \
                             `responsivity_csv = \"file.csv\"`"
                        .into(),
                })
            }
        };
        let spec = DetectorSpec {
            name: self.name,
            material: self.material,
            active_area_m2: self.active_area_m2,
            wavelength_min_m: self.wavelength_min_m,
            wavelength_max_m: self.wavelength_max_m,
            rise_time_s: self.rise_time_s,
            bandwidth_hz: self.bandwidth_hz,
            reverse_bias_v: self.reverse_bias_v,
            saturation_current_298k_a: self.saturation_current_298k_a,
            shunt_resistance_ohm: self.shunt_resistance_ohm,
            nep_w_per_sqrt_hz: self.nep_w_per_sqrt_hz,
            max_photocurrent_a: self.max_photocurrent_a,
            responsivity,
        };
        spec.validate()?;
        Ok(spec)
    }
}

impl TryFrom<DetectorFile> for DetectorSpec {
    type Error = PhysicsError;
    fn try_from(file: DetectorFile) -> Result<Self, PhysicsError> {
        file.into_spec(&mut |path: &str| {
            Err(format!(
                "no file reader here: load `{path}` with DetectorSpec::from_toml_str"
            ))
        })
    }
}

/// `value` finite and accepted by `ok`, else an OutOfRange error naming `field`.
fn check(field: &str, value: f64, ok: bool, allowed: &str) -> Result<(), PhysicsError> {
    if value.is_finite() && ok {
        Ok(())
    } else {
        Err(PhysicsError::out_of_range(field, value, allowed))
    }
}

impl DetectorSpec {
    /// A built-in detector by name, case-insensitive: `det36a` (Si) or `det10c` (InGaAs).
    pub fn builtin(name: &str) -> Result<DetectorSpec, PhysicsError> {
        let unknown = || PhysicsError::UnknownDetector {
            name: name.to_string(),
            known: BUILTIN_NAMES.iter().map(|s| s.to_string()).collect(),
        };
        // The shipped CSVs are tested to parse; a failure here is a build defect, reported
        // as an error rather than a panic all the same.
        match name.to_ascii_lowercase().as_str() {
            "det36a" => Ok(DetectorSpec {
                name: "DET36A".into(),
                material: Material::Silicon,
                active_area_m2: 13.0e-6,
                wavelength_min_m: 350e-9,
                wavelength_max_m: 1100e-9,
                rise_time_s: 14e-9,
                bandwidth_hz: 25e6,
                reverse_bias_v: 10.0,
                saturation_current_298k_a: 0.35e-9,
                shunt_resistance_ohm: 1e9,
                nep_w_per_sqrt_hz: 1.6e-14,
                max_photocurrent_a: None,
                responsivity: ResponsivityTable::from_csv(DET36A_CSV)?,
            }),
            "det10c" => Ok(DetectorSpec {
                name: "DET10C".into(),
                material: Material::InGaAs {
                    gallium_fraction: 0.47,
                },
                active_area_m2: 0.8e-6,
                wavelength_min_m: 900e-9,
                wavelength_max_m: 1700e-9,
                rise_time_s: 10e-9,
                bandwidth_hz: 35e6,
                reverse_bias_v: 5.0,
                saturation_current_298k_a: 1.0e-9,
                shunt_resistance_ohm: 10e9,
                nep_w_per_sqrt_hz: 2.5e-14,
                max_photocurrent_a: None,
                responsivity: ResponsivityTable::from_csv(DET10C_CSV)?,
            }),
            _ => Err(unknown()),
        }
    }

    /// The built-in detector names accepted by [`DetectorSpec::builtin`].
    pub fn builtin_names() -> &'static [&'static str] {
        BUILTIN_NAMES
    }

    /// Parses a detector TOML (format: `src/data/det36a.toml`) and validates it.
    ///
    /// The responsivity is either inline, `responsivity = [[wavelength_m, a_per_w], ...]`
    /// (strictly increasing wavelengths), or `responsivity_csv = "path.csv"`, for which
    /// `read_csv(path)` must return the CSV text (the caller resolves the path relative to
    /// the TOML's directory; this crate does no I/O). Unknown keys are errors.
    pub fn from_toml_str(
        text: &str,
        read_csv: &mut dyn FnMut(&str) -> Result<String, String>,
    ) -> Result<DetectorSpec, PhysicsError> {
        let file: DetectorFile = toml::from_str(text).map_err(|e| PhysicsError::Parse {
            what: "detector TOML".into(),
            detail: e.to_string().trim_end().to_string(),
        })?;
        file.into_spec(read_csv)
    }

    /// Checks every field is finite and in range; the error names the field and the range.
    pub fn validate(&self) -> Result<(), PhysicsError> {
        if self.name.trim().is_empty() {
            return Err(PhysicsError::Invalid {
                field: "name".into(),
                detail: "must not be empty".into(),
            });
        }
        self.material.validate()?;
        let a = self.active_area_m2;
        check("active_area_m2", a, a > 0.0, "finite > 0 m²")?;
        let lo = self.wavelength_min_m;
        check("wavelength_min_m", lo, lo > 0.0, "finite > 0 m")?;
        let hi = self.wavelength_max_m;
        check(
            "wavelength_max_m",
            hi,
            hi > lo,
            &format!(
                "finite > wavelength_min_m ({} m)",
                crate::error::fmt_num(lo)
            ),
        )?;
        let t = self.rise_time_s;
        check("rise_time_s", t, t > 0.0, "finite > 0 s")?;
        let b = self.bandwidth_hz;
        check("bandwidth_hz", b, b > 0.0, "finite > 0 Hz")?;
        let v = self.reverse_bias_v;
        check(
            "reverse_bias_v",
            v,
            v >= 0.0,
            "finite ≥ 0 V (the magnitude of the reverse bias; forward bias is not modelled)",
        )?;
        let i = self.saturation_current_298k_a;
        check("saturation_current_298k_a", i, i >= 0.0, "finite ≥ 0 A")?;
        let r = self.shunt_resistance_ohm;
        check("shunt_resistance_ohm", r, r > 0.0, "finite > 0 Ω")?;
        let n = self.nep_w_per_sqrt_hz;
        check("nep_w_per_sqrt_hz", n, n >= 0.0, "finite ≥ 0 W/√Hz")?;
        if let Some(m) = self.max_photocurrent_a {
            check("max_photocurrent_a", m, m > 0.0, "finite > 0 A")?;
        }
        Ok(())
    }

    /// E_g(T) \[eV\] of the detector's material.
    pub fn bandgap_ev(&self, temperature_k: f64) -> f64 {
        bandgap_ev(&self.material, temperature_k)
    }

    /// I_s(T) = C_n·A_P·T^{3/2}·exp(−E_g(T)/(2 k_B T)) \[A\], C_n·A_P calibrated so that
    /// I_s(298 K) = `saturation_current_298k_a` (erratum 5).
    ///
    /// Evaluated as a ratio to 298 K in log space: no overflow, and at a few kelvin it
    /// underflows to exactly 0 (never NaN). T ≤ 0 gives 0, the T → 0⁺ limit.
    pub fn saturation_current_a(&self, temperature_k: f64) -> f64 {
        let t = temperature_k;
        if t.is_nan() {
            return f64::NAN;
        }
        if t <= 0.0 || self.saturation_current_298k_a == 0.0 {
            return 0.0;
        }
        let t0 = REFERENCE_TEMPERATURE_K;
        // erratum 1: E_g in eV over k_B in eV/K
        let exponent = |tk: f64| self.bandgap_ev(tk) / (2.0 * BOLTZMANN_EV_PER_K * tk);
        let ln_ratio = 1.5 * (t / t0).ln() - exponent(t) + exponent(t0);
        (self.saturation_current_298k_a.ln() + ln_ratio).exp()
    }

    /// Shockley bracket magnitude for reverse bias V: 1 − exp(−qV/(k_B T)) ∈ [0, 1).
    ///
    /// With V_A = −V the bracket of Eq. 4 is exp(qV_A/k_B T) − 1 = −this (erratum 4);
    /// `-expm1` keeps it exact for small qV/k_B T and it can never overflow.
    pub fn bias_bracket(&self, temperature_k: f64) -> f64 {
        let t = non_negative(temperature_k);
        if t == 0.0 {
            // any reverse bias fully saturates the junction at T → 0⁺
            return if self.reverse_bias_v > 0.0 { 1.0 } else { 0.0 };
        }
        -(-ELEMENTARY_CHARGE_C * self.reverse_bias_v / (BOLTZMANN_J_PER_K * t)).exp_m1()
    }

    /// Dark current magnitude |I_D| = I_s(T)·(1 − exp(−qV/(k_B T))) ≥ 0 \[A\] (Eq. 4, reverse
    /// biased); it adds to the photocurrent.
    pub fn dark_current_a(&self, temperature_k: f64) -> f64 {
        self.saturation_current_a(temperature_k) * self.bias_bracket(temperature_k)
    }

    /// Responsivity \[A/W\]: the table value, 0 outside [wavelength_min_m, wavelength_max_m].
    pub fn responsivity_a_per_w(&self, wavelength_m: f64) -> f64 {
        if wavelength_m >= self.wavelength_min_m && wavelength_m <= self.wavelength_max_m {
            self.responsivity.at(wavelength_m)
        } else {
            0.0
        }
    }

    /// Mean photocurrent I_P = R(λ)·P \[A\] (Eq. 1), linear (no saturation applied).
    pub fn photocurrent_a(&self, power_w: f64, wavelength_m: f64) -> f64 {
        self.responsivity_a_per_w(wavelength_m) * power_w
    }

    /// Clips a current to `max_photocurrent_a` when one is set (the saturation extra).
    pub fn saturate_a(&self, current_a: f64) -> f64 {
        match self.max_photocurrent_a {
            Some(max) if current_a > max => max,
            _ => current_a,
        }
    }

    /// Thermal (Johnson–Nyquist) noise σ_th = sqrt(4 k_B T B / R_sh) \[A\] (Eq. 10).
    pub fn thermal_noise_a(&self, temperature_k: f64) -> f64 {
        (4.0 * BOLTZMANN_J_PER_K * non_negative(temperature_k) * self.bandwidth_hz
            / self.shunt_resistance_ohm)
            .sqrt()
    }

    /// Default photon-counting window τ = 1/(2B) \[s\]: its Poisson statistics equal Eq. 8's σ_P.
    pub fn default_window_s(&self) -> f64 {
        0.5 / self.bandwidth_hz
    }

    /// Model NEP \[W/√Hz\] = sqrt(2 q I_D + 4 k_B T / R_sh) / R(λ): the dark noise density over
    /// the responsivity (a check against the data sheet's NEP); `None` where R(λ) = 0.
    pub fn model_nep_w_per_sqrt_hz(&self, temperature_k: f64, wavelength_m: f64) -> Option<f64> {
        let r = self.responsivity_a_per_w(wavelength_m);
        if r > 0.0 {
            let density_a2_per_hz = 2.0 * ELEMENTARY_CHARGE_C * self.dark_current_a(temperature_k)
                + 4.0 * BOLTZMANN_J_PER_K * non_negative(temperature_k) / self.shunt_resistance_ohm;
            Some(density_a2_per_hz.sqrt() / r)
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::{quantum_efficiency, SILICON};

    const DET36A_TOML: &str = include_str!("data/det36a.toml");
    const DET10C_TOML: &str = include_str!("data/det10c.toml");

    fn det(name: &str) -> DetectorSpec {
        DetectorSpec::builtin(name).unwrap()
    }

    fn data_reader(path: &str) -> Result<String, String> {
        match path {
            "det36a_responsivity.csv" => Ok(DET36A_CSV.to_string()),
            "det10c_responsivity.csv" => Ok(DET10C_CSV.to_string()),
            other => Err(format!("no such file `{other}`")),
        }
    }

    #[test]
    fn builtins_by_name_case_insensitive_and_valid() {
        for &n in DetectorSpec::builtin_names() {
            let d = det(n);
            d.validate().unwrap();
            assert_eq!(det(&n.to_uppercase()), d);
            let count = d.responsivity.points().len();
            assert!((10..=40).contains(&count), "{n}: {count} points");
        }
        let e = DetectorSpec::builtin("det99").unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown detector `det99`: known detectors are det36a, det10c"
        );
    }

    #[test]
    fn builtin_toml_files_give_the_builtin_specs() {
        let mut reader = data_reader;
        assert_eq!(
            DetectorSpec::from_toml_str(DET36A_TOML, &mut reader).unwrap(),
            det("det36a")
        );
        assert_eq!(
            DetectorSpec::from_toml_str(DET10C_TOML, &mut reader).unwrap(),
            det("det10c")
        );
    }

    #[test]
    fn table2_bandwidths_follow_rise_times() {
        // erratum 6: B = 0.35 / t_r
        for n in ["det36a", "det10c"] {
            let d = det(n);
            assert!((d.bandwidth_hz - 0.35 / d.rise_time_s).abs() < 1e-6 * d.bandwidth_hz);
        }
        assert_eq!(det("det36a").bandwidth_hz, 25e6);
        assert_eq!(det("det10c").bandwidth_hz, 35e6);
    }

    #[test]
    fn typical_responsivity_shapes_and_physical_quantum_efficiency() {
        let si = det("det36a");
        assert!((si.responsivity_a_per_w(520e-9) - 0.30).abs() < 0.02);
        let (peak_m, peak) = si.responsivity.peak();
        assert!((960e-9..=980e-9).contains(&peak_m) && (peak - 0.65).abs() < 0.02);
        assert!((si.responsivity_a_per_w(1100e-9) - 0.10).abs() < 0.02);
        assert!(si.responsivity_a_per_w(350e-9) < 0.06);
        let ingaas = det("det10c");
        assert!((ingaas.responsivity_a_per_w(900e-9) - 0.6).abs() < 0.03);
        assert!((ingaas.responsivity_a_per_w(1550e-9) - 1.0).abs() < 0.03);
        assert!((ingaas.responsivity_a_per_w(1600e-9) - 1.0).abs() < 0.03);
        assert!(ingaas.responsivity_a_per_w(1700e-9) < 0.6);
        for d in [si, ingaas] {
            for &(wl, r) in d.responsivity.points() {
                let eta = quantum_efficiency(r, wl);
                assert!(eta <= 1.0, "{}: η = {eta} at {wl} m", d.name);
            }
        }
    }

    #[test]
    fn responsivity_zero_outside_detector_range() {
        let si = det("det36a");
        assert_eq!(si.responsivity_a_per_w(349e-9), 0.0);
        assert_eq!(si.responsivity_a_per_w(1101e-9), 0.0);
        assert_eq!(si.responsivity_a_per_w(1550e-9), 0.0);
        assert_eq!(si.responsivity_a_per_w(f64::NAN), 0.0);
        let ingaas = det("det10c");
        assert_eq!(ingaas.responsivity_a_per_w(520e-9), 0.0);
        // a narrower range than the table also cuts it
        let mut narrow = det("det36a");
        narrow.wavelength_max_m = 600e-9;
        assert_eq!(narrow.responsivity_a_per_w(700e-9), 0.0);
        assert!(narrow.responsivity_a_per_w(520e-9) > 0.0);
    }

    #[test]
    fn saturation_current_at_298k_equals_table2() {
        for (n, i_s) in [("det36a", 0.35e-9), ("det10c", 1.0e-9)] {
            let got = det(n).saturation_current_a(298.0);
            assert!(((got - i_s) / i_s).abs() < 1e-12, "{n}: {got}");
        }
    }

    #[test]
    fn bracket_is_one_at_298k_and_bias_is_a_magnitude() {
        for n in ["det36a", "det10c"] {
            let d = det(n);
            let b = d.bias_bracket(298.0);
            assert!((b - 1.0).abs() < 1e-15, "{n}: {b}");
            let id = d.dark_current_a(298.0);
            assert!(((id - d.saturation_current_298k_a) / id).abs() < 1e-12);
        }
        // the literal +10 V reading of Table 2 (e^389 ≈ 1e169) is not expressible
        let mut d = det("det36a");
        d.reverse_bias_v = -10.0;
        let e = d.validate().unwrap_err();
        assert!(
            e.to_string()
                .starts_with("reverse_bias_v = -10 is out of range"),
            "{e}"
        );
        // bias 0: no dark current; tiny bias: bracket ≈ qV/(k_B T) (expm1 keeps it exact)
        d.reverse_bias_v = 0.0;
        assert_eq!(d.dark_current_a(298.0), 0.0);
        d.reverse_bias_v = 1e-9;
        let kt_over_q = BOLTZMANN_J_PER_K * 298.0 / ELEMENTARY_CHARGE_C;
        assert!((d.bias_bracket(298.0) / (1e-9 / kt_over_q) - 1.0).abs() < 1e-7);
    }

    #[test]
    fn dark_current_rises_monotonically_from_1_to_400k() {
        for n in ["det36a", "det10c"] {
            let d = det(n);
            let mut prev = d.dark_current_a(1.0);
            assert_eq!(prev, 0.0, "underflows to exactly 0 at 1 K");
            for t10 in 11..=4000 {
                let t = f64::from(t10) / 10.0;
                let id = d.dark_current_a(t);
                assert!(id.is_finite() && id >= prev, "{n} at {t} K");
                if prev > 0.0 {
                    assert!(id > prev, "{n} strictly rising at {t} K");
                }
                prev = id;
            }
            assert!(d.dark_current_a(400.0) > 0.0);
        }
    }

    #[test]
    fn dark_current_ratio_373_over_273_matches_eq4() {
        // Eq. 4 written out with Table 1 numbers, independently of the implementation
        let eg_si = |t: f64| 1.1557 - 7.021e-4 * t * t / (t + 1108.0);
        let kb = 8.617333262e-5;
        let eq4 = |t: f64, eg: f64| t.powf(1.5) * (-eg / (2.0 * kb * t)).exp();
        let expected = eq4(373.0, eg_si(373.0)) / eq4(273.0, eg_si(273.0));
        let d = det("det36a");
        let got = d.dark_current_a(373.0) / d.dark_current_a(273.0);
        assert!((got / expected - 1.0).abs() < 1e-10, "{got} vs {expected}");
        assert!((SILICON.bandgap_ev(373.0) - eg_si(373.0)).abs() < 1e-15);

        let eg_ingaas = |t: f64| {
            let inas = 0.417 - 2.76e-4 * t * t / (t + 93.0);
            let gaas = 1.519 - 5.405e-4 * t * t / (t + 204.0);
            inas + (gaas - inas) * 0.47 - 0.475 * 0.47 * 0.53
        };
        let expected = eq4(373.0, eg_ingaas(373.0)) / eq4(273.0, eg_ingaas(273.0));
        let d = det("det10c");
        let got = d.dark_current_a(373.0) / d.dark_current_a(273.0);
        assert!((got / expected - 1.0).abs() < 1e-10, "{got} vs {expected}");
    }

    #[test]
    fn extremes_are_finite() {
        for n in ["det36a", "det10c"] {
            let d = det(n);
            for t in [1e-3, 1.0, 4.0, 77.0, 400.0, 1000.0] {
                for v in [
                    d.saturation_current_a(t),
                    d.dark_current_a(t),
                    d.thermal_noise_a(t),
                ] {
                    assert!(v.is_finite() && v >= 0.0, "{n} at {t} K: {v}");
                }
            }
            assert_eq!(d.saturation_current_a(0.0), 0.0);
            assert_eq!(d.saturation_current_a(-1.0), 0.0);
            assert_eq!(d.thermal_noise_a(0.0), 0.0);
        }
    }

    #[test]
    fn thermal_noise_hand_value() {
        // DET36A at 298 K: sqrt(4 · 1.380649e-23 · 298 · 25e6 / 1e9)
        let expected = (4.0 * 1.380649e-23 * 298.0 * 25e6 / 1e9_f64).sqrt();
        let got = det("det36a").thermal_noise_a(298.0);
        assert!((got / expected - 1.0).abs() < 1e-14);
        assert!((got - 2.0283e-11).abs() < 1e-15, "{got}");
    }

    #[test]
    fn model_nep_is_near_the_datasheet() {
        // dark shot + thermal noise over the peak responsivity, against Table 2's NEP
        for n in ["det36a", "det10c"] {
            let d = det(n);
            let (peak_m, _) = d.responsivity.peak();
            let nep = d.model_nep_w_per_sqrt_hz(298.0, peak_m).unwrap();
            let ratio = nep / d.nep_w_per_sqrt_hz;
            assert!(
                (0.5..2.0).contains(&ratio),
                "{n}: model NEP {nep}, ratio {ratio}"
            );
        }
        assert_eq!(det("det36a").model_nep_w_per_sqrt_hz(298.0, 2e-6), None);
    }

    #[test]
    fn saturation_extra() {
        let mut d = det("det36a");
        assert_eq!(d.saturate_a(1.0), 1.0);
        d.max_photocurrent_a = Some(1e-3);
        assert_eq!(d.saturate_a(1.0), 1e-3);
        assert_eq!(d.saturate_a(1e-4), 1e-4);
        assert!((d.default_window_s() - 2e-8).abs() < 1e-22);
    }

    fn toml_err(text: &str) -> String {
        DetectorSpec::from_toml_str(text, &mut data_reader)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn toml_inline_table_form_and_serde_roundtrip() {
        let d = det("det10c");
        let text = toml::to_string(&d).unwrap();
        assert!(text.contains("responsivity = ["), "{text}");
        assert_eq!(
            DetectorSpec::from_toml_str(&text, &mut data_reader).unwrap(),
            d
        );
        assert_eq!(toml::from_str::<DetectorSpec>(&text).unwrap(), d);
        let inline = DET36A_TOML.replace(
            "responsivity_csv = \"det36a_responsivity.csv\"",
            "responsivity = [[400e-9, 0.1], [500e-9, 0.25], [600e-9, 0.38]]",
        );
        let d = DetectorSpec::from_toml_str(&inline, &mut data_reader).unwrap();
        assert_eq!(d.responsivity.points().len(), 3);
        assert!((d.responsivity_a_per_w(550e-9) - 0.315).abs() < 1e-12);
    }

    #[test]
    fn toml_errors_name_the_field() {
        let e = toml_err(&DET36A_TOML.replace("bandwidth_hz = 25e6\n", ""));
        assert!(e.contains("missing field `bandwidth_hz`"), "{e}");
        let e = toml_err(&DET36A_TOML.replace("\"silicon\"", "\"germanium\""));
        assert!(e.contains("germanium") && e.contains("silicon"), "{e}");
        let e = toml_err(&DET36A_TOML.replace("active_area_m2 = 13.0e-6", "active_area_m2 = nan"));
        assert_eq!(
            e,
            "active_area_m2 = NaN is out of range: allowed finite > 0 m²"
        );
        let e = toml_err(&DET36A_TOML.replace("reverse_bias_v = 10.0", "reverse_bias_v = -10.0"));
        assert!(e.starts_with("reverse_bias_v = -10 is out of range"), "{e}");
        let e = toml_err(&DET36A_TOML.replace("reverse_bias_v", "bias_v"));
        assert!(e.contains("unknown field `bias_v`"), "{e}");
        let e = toml_err(&DET36A_TOML.replace(
            "responsivity_csv = \"det36a_responsivity.csv\"",
            "responsivity = [[5e-7, 0.1], [4e-7, 0.2]]",
        ));
        assert!(e.contains("strictly increasing"), "{e}");
        let e = toml_err(&DET36A_TOML.replace(
            "responsivity_csv = \"det36a_responsivity.csv\"",
            "responsivity = [[4e-7, 0.1], [5e-7, -0.2]]",
        ));
        assert!(e.contains("responsivity[1].a_per_w = -0.2"), "{e}");
        let e = toml_err(&DET36A_TOML.replace("det36a_responsivity.csv", "missing.csv"));
        assert_eq!(
            e,
            "cannot read responsivity_csv `missing.csv`: no such file `missing.csv`"
        );
        let e =
            toml_err(&DET36A_TOML.replace("responsivity_csv = \"det36a_responsivity.csv\"", ""));
        assert!(e.starts_with("responsivity is invalid: missing"), "{e}");
        let e = toml_err(&DET10C_TOML.replace("gallium_fraction = 0.47", "gallium_fraction = 1.2"));
        assert!(
            e.starts_with("material.ingaas.gallium_fraction = 1.2"),
            "{e}"
        );
        let e = toml_err(
            &DET36A_TOML.replace("wavelength_max_m = 1100e-9", "wavelength_max_m = 300e-9"),
        );
        assert!(e.starts_with("wavelength_max_m = 3e-7 is out of range: allowed finite > wavelength_min_m (3.5e-7 m)"), "{e}");
        let e = toml_err("name = ");
        assert!(
            e.starts_with("cannot parse detector TOML") && e.contains("line 1"),
            "{e}"
        );
    }

    #[test]
    fn csv_error_in_a_referenced_file_names_file_and_line() {
        let mut reader =
            |_: &str| Ok("wavelength_nm,responsivity_a_per_w\n400,0.1\n300,0.2\n".to_string());
        let e = DetectorSpec::from_toml_str(DET36A_TOML, &mut reader)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("cannot parse responsivity CSV `det36a_responsivity.csv`: line 3"),
            "{e}"
        );
    }
}
