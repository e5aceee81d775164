//! Support shared by the integration tests: running the binary (`run`: a `Command` with
//! success/refusal checks; `py`: `(code, stdout, stderr)` runs, the project venv's Python and
//! its reference scripts), temporary directories that are removed when the test ends, also
//! when it fails (`temp`), the cue environment of the tiny trainer tests (`cue`), and the
//! small configs and tensors several tests build (`tiny`). Each test binary uses a part of it.
#![allow(dead_code, unused_imports)]

pub mod cue;
pub mod py;
pub mod run;
pub mod temp;
pub mod tiny;
