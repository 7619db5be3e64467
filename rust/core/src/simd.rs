//! The one place that decides which CPU path the hot kernels take: the best one the
//! CPU has, detected once, unless `SAFENAV_SIMD` asks for another.
//!
//! # `SAFENAV_SIMD`
//!
//! Read once, on the first kernel call of the process (trimmed, case-insensitive):
//!
//! - unset, empty or `auto`: the best path this CPU supports;
//! - `avx512` (x86-64 with AVX-512 F/VL/BW/DQ and the AVX2 set below), `avx2`
//!   (x86-64-v3: AVX2, FMA, BMI1/2, F16C, LZCNT, POPCNT), `portable` (the crate's
//!   compile-time baseline: SSE2 on x86-64, where `mul_add` is a libm call, so it is
//!   slow and meant as the reference and for testing);
//! - a path this CPU lacks falls back to the best one it has below it (`avx512` ->
//!   `avx2` -> `portable`), and any other value counts as `auto`. Either prints one
//!   line to stderr and is reported by [`selection`], so a CI job that asked for a
//!   path it did not get can tell. Nothing here panics or runs code the CPU lacks.
//!
//! Every path computes the same operations in the same order (fused multiply-adds
//! included), so results agree bit for bit across paths unless a kernel documents
//! otherwise; within one path they are deterministic and thread-count independent.

use std::cell::Cell;
use std::sync::OnceLock;

/// A CPU path, from the most general to the most specific.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Path {
    /// The compile-time baseline target, no runtime features.
    Portable,
    /// x86-64-v3: AVX2 + FMA (+ BMI1/2, F16C, LZCNT, POPCNT).
    Avx2,
    /// AVX-512 F/VL/BW/DQ on top of [`Path::Avx2`].
    Avx512,
}

impl Path {
    /// Every path, most general first.
    pub const ALL: [Path; 3] = [Path::Portable, Path::Avx2, Path::Avx512];

    /// The name `SAFENAV_SIMD` uses for this path.
    pub fn name(self) -> &'static str {
        match self {
            Path::Portable => "portable",
            Path::Avx2 => "avx2",
            Path::Avx512 => "avx512",
        }
    }

    /// Parses a `SAFENAV_SIMD` value; `Ok(None)` means `auto`.
    pub fn parse(value: &str) -> std::result::Result<Option<Path>, String> {
        match value.trim().to_ascii_lowercase().as_str() {
            "" | "auto" => Ok(None),
            "portable" => Ok(Some(Path::Portable)),
            "avx2" => Ok(Some(Path::Avx2)),
            "avx512" => Ok(Some(Path::Avx512)),
            other => Err(format!(
                "SAFENAV_SIMD={other:?} is not one of auto, avx512, avx2, portable"
            )),
        }
    }

    /// Whether this CPU can run the path.
    pub fn is_supported(self) -> bool {
        match self {
            Path::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Path::Avx2 => has_avx2(),
            #[cfg(target_arch = "x86_64")]
            Path::Avx512 => has_avx2() && has_avx512(),
            #[cfg(not(target_arch = "x86_64"))]
            Path::Avx2 | Path::Avx512 => false,
        }
    }

    /// The most specific path this CPU supports.
    pub fn best() -> Path {
        Path::best_up_to(Path::Avx512)
    }

    /// The most specific supported path no more specific than `limit`.
    fn best_up_to(limit: Path) -> Path {
        Path::ALL
            .into_iter()
            .rev()
            .find(|p| *p <= limit && p.is_supported())
            .unwrap_or(Path::Portable)
    }
}

impl std::fmt::Display for Path {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(target_arch = "x86_64")]
fn has_avx2() -> bool {
    use std::arch::is_x86_feature_detected as has;
    has!("avx2")
        && has!("avx")
        && has!("fma")
        && has!("bmi1")
        && has!("bmi2")
        && has!("f16c")
        && has!("lzcnt")
        && has!("popcnt")
}

#[cfg(target_arch = "x86_64")]
fn has_avx512() -> bool {
    use std::arch::is_x86_feature_detected as has;
    has!("avx512f") && has!("avx512vl") && has!("avx512bw") && has!("avx512dq")
}

/// What the process runs on and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Selection {
    /// The path every kernel takes.
    pub path: Path,
    /// The raw `SAFENAV_SIMD` value, if set.
    pub requested: Option<String>,
    /// Why `path` differs from the request (an unsupported or invalid value).
    pub note: Option<String>,
}

impl Selection {
    /// The selection for a `SAFENAV_SIMD` value (None: unset) on this CPU.
    pub fn resolve(requested: Option<&str>) -> Selection {
        let (path, note) = match requested.map(Path::parse).unwrap_or(Ok(None)) {
            Ok(None) => (Path::best(), None),
            Ok(Some(want)) if want.is_supported() => (want, None),
            Ok(Some(want)) => {
                let got = Path::best_up_to(want);
                let note = format!("SAFENAV_SIMD={want}: this CPU lacks it; using {got}");
                (got, Some(note))
            }
            Err(message) => {
                let got = Path::best();
                (got, Some(format!("{message}; using {got} (auto)")))
            }
        };
        Selection {
            path,
            requested: requested.map(str::to_owned),
            note,
        }
    }
}

/// The process-wide selection (made on first use).
pub fn selection() -> &'static Selection {
    static SELECTION: OnceLock<Selection> = OnceLock::new();
    SELECTION.get_or_init(|| {
        let requested = std::env::var("SAFENAV_SIMD").ok();
        let selection = Selection::resolve(requested.as_deref());
        if let Some(note) = &selection.note {
            eprintln!("safenav: {note}");
        }
        selection
    })
}

thread_local! {
    /// A per-thread override for tests that run one kernel on each path.
    static FORCED: Cell<Option<Path>> = const { Cell::new(None) };
}

/// The path the kernels called on this thread take.
#[inline]
pub fn path() -> Path {
    FORCED.with(Cell::get).unwrap_or_else(|| selection().path)
}

/// Runs `f` with the kernels called on this thread forced to `path`, and those of
/// the `Controller` commands it runs (the controller carries its caller's path onto
/// its pool workers); other threads keep the process-wide path. None, and `f` not
/// run, when the CPU lacks `path`. For tests and benches that compare paths in one
/// process.
pub fn with_path<R>(path: Path, f: impl FnOnce() -> R) -> Option<R> {
    path.is_supported().then(|| in_path(path, f))
}

/// Runs `f` with this thread's kernels on `path`, a value [`path`] returned (so one
/// the CPU supports): how the controller carries its caller's path onto its pool
/// workers.
pub(crate) fn in_path<R>(path: Path, f: impl FnOnce() -> R) -> R {
    struct Restore(Option<Path>);
    impl Drop for Restore {
        fn drop(&mut self) {
            FORCED.with(|c| c.set(self.0));
        }
    }
    // A path the CPU lacks would be undefined behaviour in the kernels: never force
    // one, whatever the caller passed.
    let forced = path.is_supported().then_some(path);
    let _restore = Restore(FORCED.with(|c| c.replace(forced.or(c.get()))));
    f()
}

/// The paths this CPU supports, most general first.
pub fn supported_paths() -> Vec<Path> {
    Path::ALL.into_iter().filter(|p| p.is_supported()).collect()
}

/// Defines a kernel compiled once per [`Path`] and dispatched on [`path`] at each
/// call. The body is inlined into each clone (`#[inline(always)]`), so the
/// `#[inline(always)]` helpers it calls are compiled with that clone's features.
/// Arguments are plain identifiers; lifetimes are the only generics.
macro_rules! multiversion {
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident $(<$($lt:lifetime),+ $(,)?>)?
            ($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)?
        $body:block
    ) => {
        $(#[$attr])*
        $vis fn $name $(<$($lt),+>)? ($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn portable $(<$($lt),+>)? ($($arg: $ty),*) $(-> $ret)? $body

            /// # Safety
            /// The CPU supports [`Path::Avx2`].
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,avx,fma,bmi1,bmi2,f16c,lzcnt,popcnt")]
            unsafe fn avx2 $(<$($lt),+>)? ($($arg: $ty),*) $(-> $ret)? {
                portable($($arg),*)
            }

            /// # Safety
            /// The CPU supports [`Path::Avx512`].
            #[cfg(target_arch = "x86_64")]
            #[target_feature(
                enable = "avx512f,avx512vl,avx512bw,avx512dq,avx2,avx,fma,bmi1,bmi2,f16c,lzcnt,popcnt"
            )]
            unsafe fn avx512 $(<$($lt),+>)? ($($arg: $ty),*) $(-> $ret)? {
                portable($($arg),*)
            }

            match $crate::simd::path() {
                // SAFETY: `path()` only returns a path the CPU supports
                // (`Selection::resolve`, `with_path`).
                #[cfg(target_arch = "x86_64")]
                $crate::simd::Path::Avx512 => unsafe { avx512($($arg),*) },
                // SAFETY: as above.
                #[cfg(target_arch = "x86_64")]
                $crate::simd::Path::Avx2 => unsafe { avx2($($arg),*) },
                _ => portable($($arg),*),
            }
        }
    };
}
pub(crate) use multiversion;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_parse_and_invalid_ones_are_named() {
        assert_eq!(Path::parse(""), Ok(None));
        assert_eq!(Path::parse(" Auto "), Ok(None));
        assert_eq!(Path::parse("AVX2"), Ok(Some(Path::Avx2)));
        assert_eq!(Path::parse("avx512"), Ok(Some(Path::Avx512)));
        assert_eq!(Path::parse("portable"), Ok(Some(Path::Portable)));
        let err = Path::parse("sse4").unwrap_err();
        assert!(err.contains("sse4") && err.contains("portable"), "{err}");
    }

    #[test]
    fn a_request_never_selects_a_path_the_cpu_lacks() {
        for value in [
            None,
            Some("auto"),
            Some("avx512"),
            Some("avx2"),
            Some("portable"),
            Some("x"),
        ] {
            let s = Selection::resolve(value);
            assert!(s.path.is_supported(), "{value:?} -> {s:?}");
            match value.map(Path::parse) {
                Some(Ok(Some(want))) if want.is_supported() => {
                    assert_eq!(s.path, want);
                    assert!(s.note.is_none());
                }
                Some(Ok(Some(want))) => {
                    assert!(s.path < want);
                    assert!(s.note.as_deref().unwrap().contains("lacks"));
                }
                Some(Err(_)) => {
                    assert_eq!(s.path, Path::best());
                    assert!(s.note.is_some());
                }
                _ => assert_eq!(s.path, Path::best()),
            }
        }
        assert_eq!(Selection::resolve(Some("portable")).path, Path::Portable);
    }

    multiversion! {
        /// Compiles the macro's three clones; each reports the path it ran under.
        fn which() -> Path {
            path()
        }
    }

    #[test]
    fn with_path_forces_this_thread_and_restores() {
        let before = path();
        for p in supported_paths() {
            assert_eq!(with_path(p, which), Some(p));
            assert_eq!(path(), before);
        }
        assert_eq!(
            with_path(Path::Portable, || with_path(Path::Portable, path)),
            Some(Some(Path::Portable))
        );
        if !Path::Avx512.is_supported() {
            assert_eq!(with_path(Path::Avx512, || unreachable!()), None::<()>);
        }
    }
}
