//! robosuite as the closed-loop environment of `tracekit train --closed-loop RECORDINGS`, for
//! recordings made by `scripts/sim/record.py` (RECORDINGS/sim.json).
//!
//! The simulator runs in its own Python process (`scripts/sim/serve.py`, built into the binary
//! and written to a temporary folder), started with the interpreter that recorded the
//! demonstrations (`python` of sim.json, or `$TRACEKIT_SIM_PYTHON`), and spoken to over its
//! stdin and stdout: one JSON line per request and per answer, the two camera images as raw
//! RGB bytes after an `observe` answer. serve.py's docstring is the protocol.

use std::cell::RefCell;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::rc::Rc;

use anyhow::Context;
use serde::Deserialize;
use serde_json::{Value, json};
use tracekit_trainer::{Environment, Environments, Observation, Outcome};

const SERVE_PY: &str = include_str!("../../../scripts/sim/serve.py");
const SCENE_PY: &str = include_str!("../../../scripts/sim/scene.py");

/// What `sim.json` says about the recordings' simulator.
#[derive(Deserialize)]
struct SimFile {
    simulator: String,
    python: Option<PathBuf>,
}

/// Whether `recordings` were made by scripts/sim/record.py.
pub fn is_sim_recordings(recordings: &Path) -> bool {
    recordings.join("sim.json").is_file()
}

fn env_error(message: impl Into<String>) -> tracekit_trainer::Error {
    tracekit_trainer::Error::Environment(message.into().into())
}

/// The pipe to one serve.py process.
struct Pipe {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
}

impl Pipe {
    fn request(&mut self, request: &Value) -> tracekit_trainer::Result<Value> {
        let gone = |e: std::io::Error| {
            env_error(format!(
                "the robosuite simulator process stopped ({e}); its error is above"
            ))
        };
        let mut line = serde_json::to_vec(request).map_err(|e| env_error(e.to_string()))?;
        line.push(b'\n');
        self.stdin.write_all(&line).map_err(gone)?;
        self.stdin.flush().map_err(gone)?;
        let mut answer = String::new();
        let n = self.stdout.read_line(&mut answer).map_err(gone)?;
        if n == 0 {
            return Err(env_error(
                "the robosuite simulator process stopped without answering; its error is above",
            ));
        }
        let value: Value = serde_json::from_str(&answer)
            .map_err(|e| env_error(format!("the simulator answered {answer:?}, not JSON: {e}")))?;
        if value["ok"] != Value::Bool(true) {
            return Err(env_error(format!(
                "the simulator refused {request}: {}",
                value["error"].as_str().unwrap_or("no reason given")
            )));
        }
        Ok(value)
    }

    fn read_image(&mut self, width: u32, height: u32) -> tracekit_trainer::Result<image::RgbImage> {
        let mut bytes = vec![0u8; width as usize * height as usize * 3];
        self.stdout
            .read_exact(&mut bytes)
            .map_err(|e| env_error(format!("reading an image from the simulator: {e}")))?;
        image::RgbImage::from_raw(width, height, bytes)
            .ok_or_else(|| env_error("the simulator sent an image of the wrong size"))
    }
}

impl Drop for Pipe {
    fn drop(&mut self) {
        let _ = self.stdin.write_all(b"{\"op\": \"quit\"}\n");
        let _ = self.stdin.flush();
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.wait();
        }
    }
}

/// robosuite's scenes through one simulator process.
pub struct Robosuite {
    pipe: Rc<RefCell<Pipe>>,
    scripts: PathBuf,
    /// Environment steps before a rollout counts as failed (None: sim.json's `max_steps`).
    budget: Option<usize>,
}

impl Robosuite {
    /// Start the simulator for `recordings` (a scripts/sim/record.py output); rollouts fail
    /// after `budget` steps (default: sim.json's `max_steps`).
    pub fn start(recordings: &Path, budget: Option<usize>) -> anyhow::Result<Self> {
        let sim_path = recordings.join("sim.json");
        let text = std::fs::read_to_string(&sim_path)
            .with_context(|| format!("reading {}", sim_path.display()))?;
        let sim: SimFile = serde_json::from_str(&text).with_context(|| {
            format!(
                "{}: not a scripts/sim/record.py sim.json",
                sim_path.display()
            )
        })?;
        anyhow::ensure!(
            sim.simulator == "robosuite",
            "{}: simulator `{}` is not supported (robosuite is)",
            sim_path.display(),
            sim.simulator
        );
        let python = std::env::var_os("TRACEKIT_SIM_PYTHON")
            .map(PathBuf::from)
            .or(sim.python)
            .with_context(|| {
                format!(
                    "{} names no Python interpreter; set TRACEKIT_SIM_PYTHON to the simulator venv's python (scripts/setup.sh --sim makes .venv-sim)",
                    sim_path.display()
                )
            })?;
        anyhow::ensure!(
            python.is_file(),
            "the simulator's Python {} does not exist (from {} or TRACEKIT_SIM_PYTHON; scripts/setup.sh --sim makes .venv-sim)",
            python.display(),
            sim_path.display()
        );
        let scripts =
            std::env::temp_dir().join(format!("tracekit-sim-{}-{}", std::process::id(), unique()));
        std::fs::create_dir_all(&scripts)
            .with_context(|| format!("creating {}", scripts.display()))?;
        std::fs::write(scripts.join("serve.py"), SERVE_PY)
            .and_then(|()| std::fs::write(scripts.join("scene.py"), SCENE_PY))
            .with_context(|| format!("writing the simulator scripts to {}", scripts.display()))?;
        let mut child = Command::new(&python)
            .arg(scripts.join("serve.py"))
            .arg(recordings)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting the simulator with {}", python.display()))?;
        let (Some(stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
            anyhow::bail!("the simulator process has no pipes");
        };
        Ok(Self {
            pipe: Rc::new(RefCell::new(Pipe {
                child,
                stdin,
                stdout: BufReader::new(stdout),
            })),
            scripts,
            budget,
        })
    }
}

fn unique() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos())
}

impl Drop for Robosuite {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.scripts);
    }
}

impl Environments for Robosuite {
    fn reset(&self, task: &str, scene: u64) -> tracekit_trainer::Result<Box<dyn Environment>> {
        self.pipe.borrow_mut().request(
            &json!({"op": "reset", "task": task, "scene": scene, "budget": self.budget}),
        )?;
        Ok(Box::new(RobosuiteEpisode {
            pipe: Rc::clone(&self.pipe),
        }))
    }

    fn oracle(&self, task: &str, scene: u64) -> tracekit_trainer::Result<bool> {
        let answer = self
            .pipe
            .borrow_mut()
            .request(&json!({"op": "oracle", "task": task, "scene": scene}))?;
        Ok(answer["success"].as_bool().unwrap_or(false))
    }
}

struct RobosuiteEpisode {
    pipe: Rc<RefCell<Pipe>>,
}

impl Environment for RobosuiteEpisode {
    fn observe(&mut self) -> tracekit_trainer::Result<Observation> {
        let mut pipe = self.pipe.borrow_mut();
        let answer = pipe.request(&json!({"op": "observe"}))?;
        let size = |key: &str| {
            answer[key]
                .as_u64()
                .and_then(|v| u32::try_from(v).ok())
                .ok_or_else(|| env_error(format!("the simulator's observation has no {key}")))
        };
        let (width, height) = (size("width")?, size("height")?);
        let values: Vec<f32> = answer["state"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(Value::as_f64)
                    .map(|v| v as f32)
                    .collect()
            })
            .unwrap_or_default();
        let state: [f32; 8] = values.try_into().map_err(|v: Vec<f32>| {
            env_error(format!(
                "the simulator's state has {} numbers, not 8",
                v.len()
            ))
        })?;
        let third_view = pipe.read_image(width, height)?;
        let wrist = pipe.read_image(width, height)?;
        Ok(Observation {
            third_view,
            wrist,
            state,
        })
    }

    fn step(&mut self, action: &[f32; 7]) -> tracekit_trainer::Result<Outcome> {
        let action: Vec<f64> = action.iter().map(|v| f64::from(*v)).collect();
        let answer = self
            .pipe
            .borrow_mut()
            .request(&json!({"op": "step", "action": action}))?;
        Ok(Outcome {
            done: answer["done"].as_bool().unwrap_or(true),
            success: answer["success"].as_bool().unwrap_or(false),
        })
    }
}
