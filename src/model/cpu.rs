//! Which instruction set the fast path's kernels run on, and forcing a lower one.
//!
//! Every kernel is compiled for three levels and picks one at run time; by default the
//! best the CPU has. Robot computers often lack AVX-512 (consumer x86 since Alder Lake)
//! or x86 altogether (ARM boards), so the lower levels can be forced, on a machine that
//! has AVX-512, to test and time what those computers run: per network
//! ([`crate::model::GeoRef::set_cpu_mode`]) or for the whole process through the
//! environment variable [`CPU_MODE_ENV`].

use std::fmt;
use std::str::FromStr;
use std::sync::OnceLock;

/// The environment variable that forces the default mode: `avx512`, `avx2`, `portable`,
/// `amx` (bf16 products) or `auto` (the best f32 level the CPU has; also the default
/// when it is unset).
pub const CPU_MODE_ENV: &str = "GEOREF_CPU";

/// A kernel dispatch level.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CpuMode {
    /// AVX-512F kernels (gemm's 16-lane micro-kernels, 16-lane HS and GELU loops).
    Avx512,
    /// AVX2 + FMA only, as on consumer x86 without AVX-512.
    Avx2,
    /// No x86 intrinsics: gemm's scalar micro-kernels and plain loops, compiled for the
    /// baseline target (the code an ARM board runs, minus NEON's vector units).
    Portable,
    /// Reduced precision: matrix products in bf16 on AMX tiles (f32 accumulation,
    /// [`crate::model::amx`]), every other kernel as `Avx512`. Not among [`CpuMode::ALL`]
    /// (the f32 levels) and never chosen by default: it changes results (docs/speed.md
    /// gives its tolerances and what it does to the metrics).
    Amx,
}

/// Why a mode cannot be used.
#[derive(Debug, Clone, thiserror::Error)]
pub enum CpuModeError {
    /// The name is none of the modes.
    #[error("unknown CPU mode {0:?}: expected avx512, avx2, portable, amx or auto")]
    Unknown(String),
    /// The CPU lacks the instructions the mode needs.
    #[error("this CPU cannot run the {0} kernels")]
    Unsupported(CpuMode),
    /// [`CPU_MODE_ENV`] holds an unusable value.
    #[error("{CPU_MODE_ENV}: {0}")]
    Env(Box<CpuModeError>),
}

impl CpuMode {
    /// All modes, fastest first.
    pub const ALL: [CpuMode; 3] = [CpuMode::Avx512, CpuMode::Avx2, CpuMode::Portable];

    /// The mode's name as [`CPU_MODE_ENV`] and `--cpu` spell it.
    pub fn name(self) -> &'static str {
        match self {
            CpuMode::Avx512 => "avx512",
            CpuMode::Avx2 => "avx2",
            CpuMode::Portable => "portable",
            CpuMode::Amx => "amx",
        }
    }

    /// Whether this CPU can run the mode's kernels.
    pub fn is_supported(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            CpuMode::Avx512 => std::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            CpuMode::Avx2 => std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma"),
            #[cfg(not(target_arch = "x86_64"))]
            CpuMode::Avx512 | CpuMode::Avx2 => false,
            CpuMode::Portable => true,
            CpuMode::Amx => crate::model::amx::available(),
        }
    }

    /// The modes this CPU can run, fastest first.
    pub fn supported() -> Vec<CpuMode> {
        Self::ALL.into_iter().filter(|m| m.is_supported()).collect()
    }

    /// The fastest mode this CPU can run.
    pub fn best() -> CpuMode {
        Self::ALL.into_iter().find(|m| m.is_supported()).unwrap_or(CpuMode::Portable)
    }

    /// `Ok(self)` if the CPU can run it.
    pub fn checked(self) -> Result<CpuMode, CpuModeError> {
        if self.is_supported() {
            Ok(self)
        } else {
            Err(CpuModeError::Unsupported(self))
        }
    }

    /// Parses a name, `auto` being [`CpuMode::best`], and checks the CPU can run it.
    pub fn parse_supported(name: &str) -> Result<CpuMode, CpuModeError> {
        if name.eq_ignore_ascii_case("auto") {
            return Ok(Self::best());
        }
        name.parse::<CpuMode>()?.checked()
    }

    /// The process default: [`CPU_MODE_ENV`] when set, else [`CpuMode::best`]; read once.
    pub fn from_env() -> Result<CpuMode, CpuModeError> {
        static MODE: OnceLock<Result<CpuMode, CpuModeError>> = OnceLock::new();
        MODE.get_or_init(|| match std::env::var(CPU_MODE_ENV) {
            Ok(v) if !v.trim().is_empty() => Self::parse_supported(v.trim()).map_err(|e| CpuModeError::Env(Box::new(e))),
            _ => Ok(Self::best()),
        })
        .clone()
    }
}

impl Default for CpuMode {
    /// [`CpuMode::from_env`], or the best mode where the variable is unusable (loading a
    /// network reports that error; the training modules' kernels only need some mode).
    fn default() -> Self {
        Self::from_env().unwrap_or_else(|_| Self::best())
    }
}

impl fmt::Display for CpuMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for CpuMode {
    type Err = CpuModeError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .chain([CpuMode::Amx])
            .find(|m| m.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| CpuModeError::Unknown(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_portable_always_runs() {
        for m in CpuMode::ALL {
            assert_eq!(m.name().parse::<CpuMode>().unwrap(), m);
        }
        assert!(matches!("sse9".parse::<CpuMode>(), Err(CpuModeError::Unknown(_))));
        // The bf16 mode parses but is never a default: the f32 levels are the default.
        assert_eq!("AMX".parse::<CpuMode>().unwrap(), CpuMode::Amx);
        assert!(!CpuMode::ALL.contains(&CpuMode::Amx) && CpuMode::best() != CpuMode::Amx);
        assert!(CpuMode::Portable.is_supported());
        assert_eq!(CpuMode::parse_supported("AUTO").unwrap(), CpuMode::best());
        assert_eq!(CpuMode::supported()[0], CpuMode::best());
    }
}
