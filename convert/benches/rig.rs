//! Throughput of `tracekit convert` on recordings that look like a real rig, beside the Python
//! references and `cat` of the same files.
//!
//! `cargo bench -p tracekit-convert --bench rig` writes rig recordings with the plain Python
//! libraries (`scripts/write_rig_recording.py`: 640x480 JPEG third view at 30 Hz, wrist at
//! 15 Hz, EE pose at 200 Hz, gripper JointState at 50 Hz, jittered stamps, CameraInfo,
//! `/tf_static`) as a bare MCAP (mcap, zstd chunks), a ROS 2 bag folder with MCAP storage and one
//! with sqlite3 storage, and a ROS 1 bag (rosbags), at 1x and 10x length. It then runs, in turn,
//! the `tracekit` binary the README's first command builds (`target/debug/tracekit`, or
//! `TRACEKIT_BIN`) with no profile and no flags, and the reference
//! (`scripts/reference_convert_mcap.py --rig` for MCAP, `scripts/reference_convert_bag.py
//! --rig` for the bags), each in a child process whose wall time and peak RSS are measured.
//! The bench binary itself only writes files and starts processes, so its own profile does
//! not matter: `cargo bench --profile dev` avoids a release build.
//! Environment: `TRACEKIT_BENCH_SECONDS` (length of the 1x recordings, default 10),
//! `TRACEKIT_BENCH_RUNS` (runs per measurement, the best is kept; default 3),
//! `TRACEKIT_BENCH_KEEP=DIR` (write the recordings to DIR and keep them). Besides wall
//! time (frames/s, MB/s, the ratio) it prints each side's CPU time (user + system) of that
//! run and their ratio, which the load of a shared machine moves much less.

#![allow(clippy::print_stdout, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn python() -> PathBuf {
    root().join(".venv/bin/python")
}

/// A 640x480 JPEG with the smooth gradients and edges of a scene (about 40-60 KB).
fn jpeg(seed: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(640, 480, |x, y| {
        let tile = ((x / 40 + y / 40 + seed) % 5) as u8 * 30;
        let n = (x.wrapping_mul(73) ^ y.wrapping_mul(151) ^ seed.wrapping_mul(977)) % 13;
        image::Rgb([
            ((x / 3) as u8).wrapping_add(tile),
            ((y / 2) as u8).wrapping_add(n as u8),
            tile.wrapping_add((seed * 40) as u8),
        ])
    });
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 85)
        .encode_image(&img)
        .unwrap();
    out
}

/// Wall seconds, peak RSS (KiB) and CPU seconds (user + system) of one run of `cmd`.
fn run_once(cmd: &[String]) -> (f64, u64, f64) {
    const WRAP: &str = "import resource, subprocess, sys, time\n\
        t = time.perf_counter()\n\
        r = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)\n\
        dt = time.perf_counter() - t\n\
        if r.returncode: sys.exit(r.stderr.decode())\n\
        u = resource.getrusage(resource.RUSAGE_CHILDREN)\n\
        print(dt, u.ru_maxrss, u.ru_utime + u.ru_stime)";
    let out = Command::new(python())
        .args(["-c", WRAP])
        .args(cmd)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{cmd:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|w| w.parse().unwrap())
        .collect();
    (v[0], v[1] as u64, v[2])
}

/// The best (by wall time) of `runs` runs of each command, the two taking turns (`prepare`
/// before each run of `ours`, the page cache written back before every run), so that both
/// see the machine in the same states: its speed moves by tens of percent within a minute
/// here. CPU time moves much less than wall time
/// with the load of a shared machine.
fn measure_in_turn(
    ours: &[String],
    theirs: &[String],
    runs: usize,
    prepare: impl Fn(),
) -> [(f64, u64, f64); 2] {
    let mut best = [(f64::INFINITY, 0, 0.0); 2];
    for run in 0..runs {
        // who goes first alternates too
        let order = if run % 2 == 0 { [0, 1] } else { [1, 0] };
        for side in order {
            // Each run starts with nothing left to write back: the reference does not sync
            // its output, and its write-back would otherwise fall into tracekit's next run
            // (whose parts are synced before they are renamed into place).
            let _ = Command::new("sync").status();
            let r = if side == 0 {
                prepare();
                run_once(ours)
            } else {
                run_once(theirs)
            };
            if r.0 < best[side].0 {
                best[side] = r;
            }
        }
    }
    best
}

fn files_of(path: &Path) -> Vec<PathBuf> {
    if path.is_dir() {
        let mut f: Vec<PathBuf> = std::fs::read_dir(path)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        f.sort();
        f
    } else {
        vec![path.to_path_buf()]
    }
}

fn main() {
    let seconds: u64 = std::env::var("TRACEKIT_BENCH_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    let runs: usize = std::env::var("TRACEKIT_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    let bin = std::env::var("TRACEKIT_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root().join("target/debug/tracekit"));
    assert!(
        bin.exists(),
        "{} is missing: run `cargo build` first (or set TRACEKIT_BIN)",
        bin.display()
    );
    // TRACEKIT_BENCH_KEEP=DIR: the recordings are written to DIR and kept (to profile them).
    let keep = std::env::var_os("TRACEKIT_BENCH_KEEP").map(PathBuf::from);
    let tmp = tempfile::tempdir().unwrap();
    let dir = match &keep {
        Some(d) => {
            std::fs::create_dir_all(d).unwrap();
            d.as_path()
        }
        None => tmp.path(),
    };
    // 64 different frames per camera: more than an MCAP chunk holds, so that compression does
    // not find a frame again within a chunk (real frames never repeat).
    let mut jpeg_args = Vec::new();
    for k in 0..128 {
        let p = dir.join(format!("f{k}.jpg"));
        std::fs::write(&p, jpeg(k)).unwrap();
        let flag = if k < 64 { "--jpeg" } else { "--wrist-jpeg" };
        jpeg_args.extend([flag.to_string(), p.display().to_string()]);
    }
    println!(
        "rig recordings: 640x480 JPEG ({} KB) 30 Hz + 15 Hz wrist, pose 200 Hz, gripper 50 Hz; {} s (1x); binary {}; best of {runs}",
        std::fs::metadata(dir.join("f0.jpg")).unwrap().len() / 1024,
        seconds,
        bin.display()
    );
    println!(
        "{:<26} {:>7} {:>9} | {:>9} {:>8} {:>8} {:>6} | {:>9} {:>8} {:>6} | {:>6} {:>6}",
        "recording",
        "MB",
        "cat MB/s",
        "frames/s",
        "MB/s",
        "peak MB",
        "CPU s",
        "ref fr/s",
        "peak MB",
        "CPU s",
        "ratio",
        "CPU x"
    );
    for (format, name, length) in [
        ("mcap", "rig.mcap", 1),
        ("ros2-mcap", "rig_mcap_bag", 1),
        ("ros2-sqlite3", "rig_sqlite3_bag", 1),
        ("ros1", "rig.bag", 1),
        ("mcap", "rig.mcap", 10),
        ("ros2-mcap", "rig_mcap_bag", 10),
    ] {
        let secs = seconds * length;
        let rec = dir.join(format!("{length}x_{name}"));
        let status = Command::new(python())
            .arg(root().join("scripts/write_rig_recording.py"))
            .args(["--format", format, "--out"])
            .arg(&rec)
            .args(&jpeg_args)
            .args(["--seconds", &secs.to_string()])
            .output()
            .unwrap();
        assert!(
            status.status.success(),
            "{}",
            String::from_utf8_lossy(&status.stderr)
        );
        let files = files_of(&rec);
        // The recording just written is still being written back to disk: wait for that, so
        // that the first runs do not read it while the disk is busy with it.
        for f in &files {
            std::fs::File::open(f).unwrap().sync_all().unwrap();
        }
        let bytes: u64 = files
            .iter()
            .map(|f| std::fs::metadata(f).unwrap().len())
            .sum();
        let mb = bytes as f64 / 1e6;
        // `cat FILES > /dev/null`, warm like the conversions
        let mut cat = f64::INFINITY;
        for _ in 0..runs {
            let start = Instant::now();
            for f in &files {
                std::io::copy(&mut std::fs::File::open(f).unwrap(), &mut std::io::sink()).unwrap();
            }
            cat = cat.min(start.elapsed().as_secs_f64());
        }
        let frames = (30 * secs + 1) as f64;
        let out = dir.join("ds");
        let ours_cmd = [
            bin.display().to_string(),
            "convert".into(),
            rec.display().to_string(),
            "--out".into(),
            out.display().to_string(),
        ];
        let reference: Vec<String> = if format.contains("mcap") {
            vec![
                root()
                    .join("scripts/reference_convert_mcap.py")
                    .display()
                    .to_string(),
                "--rig".into(),
                dir.join("ref").display().to_string(),
                rec.display().to_string(),
            ]
        } else {
            vec![
                root()
                    .join("scripts/reference_convert_bag.py")
                    .display()
                    .to_string(),
                "--rig".into(),
                rec.display().to_string(),
                dir.join("ref.parquet").display().to_string(),
            ]
        };
        let mut theirs_cmd = vec![python().display().to_string()];
        theirs_cmd.extend(reference);
        let [ours, theirs] = measure_in_turn(&ours_cmd, &theirs_cmd, runs, || {
            let _ = std::fs::remove_dir_all(&out);
        });
        println!(
            "{:<26} {:>7.1} {:>9.0} | {:>9.0} {:>8.0} {:>8.0} {:>6.2} | {:>9.0} {:>8.0} {:>6.2} | {:>5.1}x {:>5.1}x",
            format!("{format} {length}x ({secs} s)"),
            mb,
            mb / cat,
            frames / ours.0,
            mb / ours.0,
            ours.1 as f64 / 1024.0,
            ours.2,
            frames / theirs.0,
            theirs.1 as f64 / 1024.0,
            theirs.2,
            theirs.0 / ours.0,
            theirs.2 / ours.2,
        );
        if keep.is_none() {
            let _ = std::fs::remove_dir_all(&rec);
            let _ = std::fs::remove_file(&rec);
        }
    }
}
