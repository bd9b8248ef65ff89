//! Throughput and memory check of the network on one device (built here, run on a GPU box).
//!
//! ```text
//! gpu_check [--device cuda|cpu] [--model full|tiny] [--sizes 512,1024] [--precisions f32,bf16]
//!           [--repeats 3] [--train-steps 20] [--train-crop 256x512]
//! ```
//! (a) inference: ms per window and megapixels/s of the final regression, per size and
//! precision; (b) a short training run on synthetic scenes: it/s. Peak GPU memory is read
//! from NVML (device memory in use, which includes libtorch's caching allocator).

use std::time::Instant;

use engine::net::data::synthetic::{scene, SyntheticSpec};
use engine::net::device::{default_device, load_cuda_backend};
use engine::net::train::loss_terms;
use engine::net::{parameter_count, NetConfig, PsmNet};
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Tensor};

/// Device memory in use via NVML (`libnvidia-ml.so.1`), bytes; `None` without NVML.
type GetMemoryInfo = unsafe extern "C" fn(*mut libc::c_void, *mut [u64; 3]) -> i32;

struct Nvml {
    handle: *mut libc::c_void,
    get_memory: GetMemoryInfo,
}

impl Nvml {
    fn open(index: u32) -> Option<Self> {
        // SAFETY: dlopen/dlsym with NUL-terminated names; the symbols have the NVML C
        // signatures declared here (nvmlReturn_t is an int, nvmlMemory_t three u64).
        unsafe {
            let lib = libc::dlopen(c"libnvidia-ml.so.1".as_ptr(), libc::RTLD_NOW);
            if lib.is_null() {
                return None;
            }
            let init = libc::dlsym(lib, c"nvmlInit_v2".as_ptr());
            let by_index = libc::dlsym(lib, c"nvmlDeviceGetHandleByIndex_v2".as_ptr());
            let memory = libc::dlsym(lib, c"nvmlDeviceGetMemoryInfo".as_ptr());
            if init.is_null() || by_index.is_null() || memory.is_null() {
                return None;
            }
            let init =
                std::mem::transmute::<*mut libc::c_void, unsafe extern "C" fn() -> i32>(init);
            let by_index = std::mem::transmute::<
                *mut libc::c_void,
                unsafe extern "C" fn(u32, *mut *mut libc::c_void) -> i32,
            >(by_index);
            if init() != 0 {
                return None;
            }
            let mut handle = std::ptr::null_mut();
            if by_index(index, &mut handle) != 0 {
                return None;
            }
            Some(Self {
                handle,
                get_memory: std::mem::transmute::<*mut libc::c_void, GetMemoryInfo>(memory),
            })
        }
    }

    fn used_bytes(&self) -> Option<u64> {
        let mut m = [0u64; 3]; // total, free, used
                               // SAFETY: a valid device handle from NVML and a buffer of nvmlMemory_t's layout.
        (unsafe { (self.get_memory)(self.handle, &mut m) } == 0).then_some(m[2])
    }
}

struct Args {
    device: Device,
    model: String,
    sizes: Vec<i64>,
    precisions: Vec<String>,
    repeats: usize,
    train_steps: usize,
    train_crop: (i64, i64),
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        device: default_device(),
        model: "full".into(),
        sizes: vec![512, 1024],
        precisions: vec!["f32".into(), "bf16".into()],
        repeats: 3,
        train_steps: 20,
        train_crop: (256, 512),
    };
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let mut it = argv.chunks(2);
    for pair in &mut it {
        let [flag, value] = pair else {
            return Err(format!("{} needs a value", pair[0]));
        };
        let num = |v: &str| {
            v.parse::<i64>()
                .map_err(|_| format!("{flag}: bad number {v:?}"))
        };
        match flag.as_str() {
            "--device" => {
                a.device = match value.as_str() {
                    "cpu" => Device::Cpu,
                    "cuda" => Device::Cuda(0),
                    v => return Err(format!("--device {v}: use cpu or cuda")),
                }
            }
            "--model" => a.model = value.clone(),
            "--sizes" => a.sizes = value.split(',').map(num).collect::<Result<_, _>>()?,
            "--precisions" => a.precisions = value.split(',').map(str::to_string).collect(),
            "--repeats" => a.repeats = num(value)? as usize,
            "--train-steps" => a.train_steps = num(value)? as usize,
            "--train-crop" => {
                let (h, w) = value
                    .split_once('x')
                    .ok_or_else(|| format!("--train-crop {value}: use HxW"))?;
                a.train_crop = (num(h)?, num(w)?);
            }
            f => return Err(format!("unknown flag {f}")),
        }
    }
    Ok(a)
}

fn sync(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

fn main() -> Result<(), String> {
    load_cuda_backend();
    let args = parse_args()?;
    let config = match args.model.as_str() {
        "full" => NetConfig::default(),
        "tiny" => NetConfig::tiny(),
        m => return Err(format!("--model {m}: use full or tiny")),
    };
    let nvml = match args.device {
        Device::Cuda(i) => Nvml::open(i as u32),
        _ => None,
    };
    let mut peak = 0u64;
    let sample = |peak: &mut u64| {
        if let Some(b) = nvml.as_ref().and_then(Nvml::used_bytes) {
            *peak = (*peak).max(b);
        }
    };
    println!(
        "device {:?} ({} CUDA device(s)), model {} (D={}), libtorch {}",
        args.device,
        tch::Cuda::device_count(),
        args.model,
        config.max_disparity,
        engine::versions::LIBTORCH_BUILT
    );
    tch::manual_seed(0);
    let mut vs = nn::VarStore::new(args.device);
    let net = PsmNet::new(&vs.root(), &config).map_err(|e| e.to_string())?;
    println!("parameters: {}", parameter_count(&vs));

    for precision in &args.precisions {
        let kind = match precision.as_str() {
            "f32" => Kind::Float,
            "bf16" => Kind::BFloat16,
            p => return Err(format!("precision {p}: use f32 or bf16")),
        };
        vs.set_kind(kind);
        for &size in &args.sizes {
            let input = || Tensor::randn([1, 1, size, size], (kind, args.device));
            let (l, r) = (input(), input());
            let run = || tch::no_grad(|| net.forward_infer(&l, &r, false)).map(|reg| reg.disparity);
            let t0 = Instant::now();
            let warm = run();
            sync(args.device);
            let warm_s = t0.elapsed().as_secs_f64();
            if let Err(e) = warm {
                println!("infer {precision} {size}x{size}: failed: {e}");
                continue;
            }
            let t0 = Instant::now();
            for _ in 0..args.repeats {
                let _ = run();
                sync(args.device);
                sample(&mut peak);
            }
            let s = t0.elapsed().as_secs_f64() / args.repeats.max(1) as f64;
            println!(
                "infer {precision} {size}x{size} D={}: {:.1} ms/window ({:.2} Mpx/s; first call {:.1} ms), peak device memory {:.2} GiB",
                config.max_disparity,
                s * 1e3,
                (size * size) as f64 / s / 1e6,
                warm_s * 1e3,
                peak as f64 / (1u64 << 30) as f64
            );
        }
    }
    vs.set_kind(Kind::Float);

    if args.train_steps > 0 {
        let (h, w) = args.train_crop;
        let spec = SyntheticSpec {
            width: w as usize,
            height: h as usize,
            max_disparity: (config.max_disparity as f32).min(w as f32 / 2.0),
            ..SyntheticSpec::default()
        };
        let mut opt = nn::Adam::default()
            .build(&vs, 1e-3)
            .map_err(|e| e.to_string())?;
        let mut step_times = vec![];
        for step in 0..args.train_steps {
            let s = scene(&spec, step as u64);
            let norm = |v: &[f32]| {
                let t = Tensor::from_slice(v).view([1, 1, h, w]);
                let t = (&t - t.mean(Kind::Float)) / (t.std(true) + 1e-6);
                t.to_device(args.device)
            };
            let gt = Tensor::from_slice(&s.disparity.data)
                .view([1, h, w])
                .to_device(args.device);
            let t0 = Instant::now();
            let outs = net
                .forward_train(&norm(&s.left.data), &norm(&s.right.data))
                .map_err(|e| e.to_string())?;
            let (_, loss) = loss_terms(&outs, &gt, config.max_disparity as f64);
            opt.backward_step(&loss);
            sync(args.device);
            sample(&mut peak);
            step_times.push(t0.elapsed().as_secs_f64());
            if step % 5 == 0 || step + 1 == args.train_steps {
                println!("train step {step}: loss {:.3}", loss.double_value(&[]));
            }
        }
        let steady = &step_times[step_times.len().min(2)..];
        let mean = if steady.is_empty() {
            step_times.iter().sum::<f64>() / step_times.len() as f64
        } else {
            steady.iter().sum::<f64>() / steady.len() as f64
        };
        println!(
            "train {h}x{w} batch 1 D={}: {:.2} it/s (mean of steps after the first two), peak device memory {:.2} GiB",
            config.max_disparity,
            1.0 / mean,
            peak as f64 / (1u64 << 30) as f64
        );
    }
    Ok(())
}
