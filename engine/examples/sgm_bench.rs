//! Times the SGM matcher on a rectified pair of 8- or 16-bit binary PGM files, for
//! `scripts/bench-sgm` (which times OpenCV's StereoSGBM on the same pair beside it).
//!
//! `sgm_bench REFERENCE.pgm TARGET.pgm MIN_PX MAX_PX [REPEATS] [THREADS] [OUT.f32]`
//!
//! Prints one line per timed run (`run_ms <milliseconds>`, then `cpu_ms <milliseconds>`,
//! the process's CPU time during the run) after one untimed warm-up run,
//! and writes the last disparity map as raw little-endian f32 (NaN invalid) to `OUT.f32`.
//! `SGM_CONFIG` may hold a JSON `SgmConfig` (missing fields default), e.g.
//! `SGM_CONFIG='{"paths": "four", "subpixel": "equiangular"}'`.

use std::time::Instant;

use engine::image::Image;
use engine::matching::{DisparityRange, Matcher, RectifiedPair, SgmConfig, SgmMatcher};

fn read_pgm(path: &str) -> Result<Image<f32>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{path}: {e}"))?;
    let mut fields = Vec::new();
    let mut pos = 0;
    while fields.len() < 4 {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if pos < bytes.len() && bytes[pos] == b'#' {
            while pos < bytes.len() && bytes[pos] != b'\n' {
                pos += 1;
            }
            continue;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if start == pos {
            return Err(format!("{path}: truncated PGM header"));
        }
        fields.push(String::from_utf8_lossy(&bytes[start..pos]).into_owned());
    }
    if fields[0] != "P5" {
        return Err(format!("{path}: not a binary PGM (magic {:?})", fields[0]));
    }
    let parse = |s: &str, what: &str| {
        s.parse::<usize>()
            .map_err(|_| format!("{path}: bad PGM {what} {s:?}"))
    };
    let (width, height, maxval) = (
        parse(&fields[1], "width")?,
        parse(&fields[2], "height")?,
        parse(&fields[3], "maxval")?,
    );
    let data = &bytes[(pos + 1).min(bytes.len())..];
    let pixels: Vec<f32> = if maxval < 256 {
        data.iter().map(|&b| b as f32).collect()
    } else {
        data.chunks_exact(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]) as f32)
            .collect()
    };
    Image::from_vec(
        width,
        height,
        pixels.into_iter().take(width * height).collect(),
    )
    .ok_or_else(|| format!("{path}: fewer pixels than {width}×{height}"))
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 5 {
        return Err(
            "usage: sgm_bench REFERENCE.pgm TARGET.pgm MIN_PX MAX_PX [REPEATS] [THREADS] [OUT.f32]"
                .into(),
        );
    }
    let number = |i: usize, what: &str| -> Result<i64, String> {
        args[i]
            .parse()
            .map_err(|_| format!("{what} {:?} is not an integer", args[i]))
    };
    let reference = read_pgm(&args[1])?;
    let target = read_pgm(&args[2])?;
    let range = DisparityRange {
        min_px: number(3, "MIN_PX")? as i32,
        max_px: number(4, "MAX_PX")? as i32,
    };
    let repeats = if args.len() > 5 {
        number(5, "REPEATS")? as usize
    } else {
        5
    };
    let threads = if args.len() > 6 {
        number(6, "THREADS")? as usize
    } else {
        2
    };
    let (w, h) = (reference.width, reference.height);
    let pair = RectifiedPair {
        reference,
        target,
        reference_mask: Image::filled(w, h, true),
        target_mask: Image::filled(w, h, true),
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| format!("thread pool: {e}"))?;
    let config: SgmConfig = match std::env::var("SGM_CONFIG") {
        Ok(json) => serde_json::from_str(&json).map_err(|e| format!("SGM_CONFIG: {e}"))?,
        Err(_) => SgmConfig::default(),
    };
    let matcher = SgmMatcher::new(config);
    let mut map = pool
        .install(|| matcher.match_pair(&pair, range))
        .map_err(|e| e.to_string())?;
    for _ in 0..repeats {
        let (start, cpu_start) = (Instant::now(), process_cpu_ms());
        map = pool
            .install(|| matcher.match_pair(&pair, range))
            .map_err(|e| e.to_string())?;
        println!("run_ms {:.3}", start.elapsed().as_secs_f64() * 1e3);
        if let (Some(before), Some(after)) = (cpu_start, process_cpu_ms()) {
            println!("cpu_ms {:.3}", after - before);
        }
    }
    if let Some(out) = args.get(7) {
        let bytes: Vec<u8> = map
            .disparity_px
            .data
            .iter()
            .flat_map(|d| d.to_le_bytes())
            .collect();
        std::fs::write(out, bytes).map_err(|e| format!("{out}: {e}"))?;
    }
    Ok(())
}

/// CPU time (user + system) of the whole process so far, in milliseconds: on a shared
/// machine it varies less than the wall time.
fn process_cpu_ms() -> Option<f64> {
    #[cfg(unix)]
    {
        let mut usage = std::mem::MaybeUninit::<libc::rusage>::zeroed();
        // SAFETY: getrusage fills the struct it is given.
        if unsafe { libc::getrusage(libc::RUSAGE_SELF, usage.as_mut_ptr()) } == 0 {
            // SAFETY: initialised by the successful call.
            let usage = unsafe { usage.assume_init() };
            let ms = |t: libc::timeval| t.tv_sec as f64 * 1e3 + t.tv_usec as f64 / 1e3;
            return Some(ms(usage.ru_utime) + ms(usage.ru_stime));
        }
    }
    None
}

fn main() {
    if let Err(message) = run() {
        eprintln!("sgm_bench: {message}");
        std::process::exit(1);
    }
}
