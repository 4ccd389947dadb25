//! The GPU engine: buffers, pipelines, and how steps, cuts and read-backs are encoded.
//!
//! # Method
//!
//! Positions and velocities live in two pairs of device buffers (front and back); an
//! integration reads the front pair and writes the back one, and the two swap. Each pair
//! has its own bind group, so a swap is a different bind group, not a copy. A step is one
//! compute pass with one dispatch per integration (`solver.integrations`; two when the
//! stages run split, see [`GpuEngine::split_stages`]), preceded by clearing the two
//! per-step stats words (longest spring, largest move) that bound the cut's reach.
//!
//! Steps are recorded into one command encoder and submitted together, every
//! [`BATCH`] steps or as soon as something needs the results (a cut, a read-back) or
//! changes what the kernels read (parameters, external forces): nothing is read back per
//! step. An unphysical state (non-finite, a spring's ends closing in too fast or a spring
//! too long, past the bounds of
//! `sectio_core::step::instability_bounds`) sets sticky bits the engine reads every
//! [`CHECK_EVERY`] steps and at every read-back (16 bytes). A check that finds none copies
//! positions and velocities into a checkpoint pair on the device (24 bytes per particle,
//! a device-side copy); one that finds some copies the checkpoint back, so a failed run
//! ends on the last state known to be physical, at most [`CHECK_EVERY`] steps old, as
//! the CPU engine ends on the state before the failing integration. (A checkpoint has
//! passed the bounds measured on the state an integration produces: non-finite values and
//! the runaway bound. The springs' bounds are measured when the next integration starts
//! from it, as on the CPU.)
//! `sync` reads the positions back once per change: a second call before the next step
//! (a frame and a summary at the same step) returns what the first found.
//!
//! A blade move is one more submission: a kernel appends the particles the move passes,
//! with their signed distances to the blade (their sides, and where the cut springs
//! crossed it); they come back (one read-back, or two when more than [`FIRST_READ`]
//! did), sorted the way the CPU finds them, and the CPU's own decision
//! (`cut::label_and_break`) labels them and breaks the springs in the CPU's mirror of the
//! masks, from which the pieces follow. That decision also labels the crack front from
//! the mirror's positions, so a blade move first makes them current (`sync`; nothing is
//! read when they are). The new masks of the particles that lost springs
//! go back to the device in one small write and one dispatch. So both engines break the
//! same springs by construction; the device does the O(N) search.
//!
//! # Decision: pieces on the CPU
//!
//! The pieces tracker needs only the broken springs, which have to come back anyway to
//! tell the user what was cut; its work per blade move is microseconds (see `bench --cut`),
//! far less than a device round trip. So the GPU cuts, the CPU follows the pieces.

use std::sync::{Arc, Mutex};

use sectio_core::contact::Candidates;
use sectio_core::cut::{
    BladeMove, CutAlgorithm, CutReport, Passed, SideLabels, label_and_break, moves_cut, reach_bound,
};
use sectio_core::engine::{Backend, Engine, EngineError};
use sectio_core::lattice::Lattice;
use sectio_core::obstacle::Obstacle;
use sectio_core::params::Params;
use sectio_core::state::{State, flags};
use sectio_core::step::{BlowUp, ExternalForce, Instability};

use crate::GpuError;
use crate::contacts::{ContactDispatch, ContactPipelines, DeviceContacts, StepBuffers};
use crate::uniforms::{
    CutParams, FLAG_PINNED, MAX_GROUPS, ObstacleParams, StepParams, UNSTABLE_NON_FINITE,
    UNSTABLE_RUNAWAY, UNSTABLE_TOO_FAST, WORKGROUP,
};

/// Steps recorded before a submission.
pub const BATCH: u32 = 32;
/// Steps between two checks of the blow-up flag.
pub const CHECK_EVERY: u64 = 256;
/// Broken springs read back with the count; more need a second read-back.
pub const FIRST_READ: u32 = 16_384;
/// Two vec4 per forced particle (step.wgsl).
const FORCE_SLOT_BYTES: usize = 32;

/// Where the viewer finds the current positions buffer of a GPU engine it handed to a
/// simulation: the engine updates it whenever the front pair changes.
#[derive(Clone, Debug, Default)]
pub struct PositionFeed(Arc<Mutex<Option<wgpu::Buffer>>>);

impl PositionFeed {
    /// The buffer holding the positions as of the last step (x, then y, then z).
    pub fn current(&self) -> Option<wgpu::Buffer> {
        self.0.lock().ok().and_then(|b| b.clone())
    }

    fn publish(&self, buffer: Option<wgpu::Buffer>) {
        if let Ok(mut b) = self.0.lock() {
            *b = buffer;
        }
    }
}

/// The reach the step's statistics words give: longest spring and largest squared move.
fn stats_reach(stats: &[u32]) -> f32 {
    reach_bound(f32::from_bits(stats[0]), f32::from_bits(stats[1]).sqrt())
}

/// Little-endian bytes of words, for `write_buffer`.
fn bytes(words: &[u32]) -> &[u8] {
    bytemuck::cast_slice(words)
}

/// Device buffers for one lattice size.
struct Buffers {
    n: usize,
    pos: [wgpu::Buffer; 2],
    vel: [wgpu::Buffer; 2],
    /// Positions and velocities as of the last check that found the state physical.
    checkpoint: [wgpu::Buffer; 2],
    alive: wgpu::Buffer,
    flags: wgpu::Buffer,
    /// Each particle's 1 / mass and its springs' shares of their cells (three words per
    /// particle, `SpringShares::packed_words`): set by the upload, never changed here.
    inv_mass: wgpu::Buffer,
    shares: wgpu::Buffer,
    forces: wgpu::Buffer,
    force_slots: usize,
    stats: wgpu::Buffer,
    candidates: wgpu::Buffer,
    broken: wgpu::Buffer,
    broken_capacity: u32,
    /// Indexed by the front pair.
    step_groups: Vec<wgpu::BindGroup>,
    cut_groups: Vec<wgpu::BindGroup>,
}

struct Pipelines {
    step_layout: wgpu::BindGroupLayout,
    cut_layout: wgpu::BindGroupLayout,
    /// Stages 1, 2 and 4 fused (step.wgsl).
    integrate: wgpu::ComputePipeline,
    /// Stages 1 and 2, then stage 4, then the statistics: the split order.
    integrate_free: wgpu::ComputePipeline,
    collide: wgpu::ComputePipeline,
    measure: wgpu::ComputePipeline,
    /// The particles a blade move passes, with their sides (cut.wgsl).
    passed: wgpu::ComputePipeline,
    /// The host's new masks after a cut.
    set_masks: wgpu::ComputePipeline,
    obstacle_layout: wgpu::BindGroupLayout,
    /// A blade holding the material back (obstacle.wgsl).
    hold_back: wgpu::ComputePipeline,
    /// The particle contacts (contact.wgsl).
    contact: Arc<ContactPipelines>,
    /// The colour of a VBD sweep (step.wgsl's group 1: a uniform at a dynamic offset).
    colour_layout: wgpu::BindGroupLayout,
    /// VBD (step.wgsl): the start, one colour's sweep, the springs' bound, the finish.
    vbd_begin: wgpu::ComputePipeline,
    vbd_sweep: wgpu::ComputePipeline,
    vbd_springs: wgpu::ComputePipeline,
    vbd_finish: wgpu::ComputePipeline,
}

/// Bytes between the colours of [`GpuEngine::colours`]: WebGPU's uniform offset alignment.
const COLOUR_STRIDE: u64 = 256;

/// The GPU backend of [`Engine`]; see the module docs.
pub struct GpuEngine {
    device: wgpu::Device,
    queue: wgpu::Queue,
    adapter: wgpu::AdapterInfo,
    pipelines: Pipelines,
    step_params: wgpu::Buffer,
    /// The 27 colours of a VBD sweep, (ix, iy, iz) mod 3, [`COLOUR_STRIDE`] apart, and
    /// their bind group.
    colours: wgpu::BindGroup,
    cut_params: wgpu::Buffer,
    buffers: Option<Buffers>,
    /// Which position/velocity pair is current.
    front: usize,
    pending: Option<wgpu::CommandEncoder>,
    pending_steps: u32,
    last_step_params: Option<StepParams>,
    feed: PositionFeed,
    /// Run the step's stages as separate dispatches (see [`GpuEngine::split_stages`]).
    split: bool,
    /// The flag words as on the device: pinned bit, force slot.
    device_flags: Vec<u32>,
    /// Particles that have a force slot, in slot order, and their forces.
    forced: Vec<(u32, [f32; 8])>,
    steps_since_check: u64,
    /// Time and step count of the checkpoint buffers, and their springs' reach.
    checkpoint_at: (f64, u64),
    checkpoint_reach: f32,
    /// The lattice's spacing, for the instability bounds in messages, and whether the
    /// last step's parameters were inside the stability estimate.
    spacing: f32,
    inside_estimate: bool,
    /// Whether the last step ran the large-step solver (for the messages).
    implicit: bool,
    /// What the last `sync` found, while the device state has not changed since: a
    /// second sync (a frame and a summary at the same step) reads nothing back.
    synced: Option<Result<(), EngineError>>,
    /// Staging buffer of the blade move's read-back.
    cut_staging: Option<wgpu::Buffer>,
    /// Device copies of the obstacles' side labels, one per obstacle of the last step.
    obstacles: Vec<ObstacleSlot>,
    /// The particle contacts' buffers, once a step has had contacts.
    contacts: Option<DeviceContacts>,
    /// Changes whenever the flags (pins) are uploaded: the contacts' list holds them.
    pins_version: u64,
    errors: Arc<Mutex<Vec<String>>>,
}

/// Workgroups of each VBD colour's dispatch on a lattice of `dims`, in the sweep's order
/// (colour 9·(ix mod 3) + 3·(iy mod 3) + iz mod 3).
fn colour_groups(dims: [usize; 3]) -> [u32; 27] {
    std::array::from_fn(|c| {
        let count = |n: usize, a: usize| (n + 2 - a) / 3;
        let particles = count(dims[0], c / 9) * count(dims[1], c / 3 % 3) * count(dims[2], c % 3);
        groups_for(particles)
    })
}

/// Storage buffers of the step's bind group (bindings 1 to 10).
const STEP_STORAGE_BUFFERS: u32 = 10;

/// One obstacle's device buffers: its parameters, the particles it passed with their
/// sides, and the bind groups for both orientations of the position and velocity pairs.
struct ObstacleSlot {
    params: wgpu::Buffer,
    /// The particles the blade passed, with their sides (`SideLabels::passed_words`).
    passed: wgpu::Buffer,
    /// Particles the list holds.
    capacity: usize,
    /// Workgroups of the kernel's dispatch: enough for the particles passed.
    dispatch: u32,
    groups: [wgpu::BindGroup; 2],
    last: Option<ObstacleParams>,
    /// The label set (`SideLabels::generation`) and count the device copy holds.
    uploaded: (u64, usize),
}

pub(crate) fn storage(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

pub(crate) fn uniform(binding: u32) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

pub(crate) fn entry(binding: u32, buffer: &wgpu::Buffer) -> wgpu::BindGroupEntry<'_> {
    wgpu::BindGroupEntry {
        binding,
        resource: buffer.as_entire_binding(),
    }
}

pub(crate) fn groups_for(n: usize) -> u32 {
    (n as u32).div_ceil(WORKGROUP).clamp(1, MAX_GROUPS)
}

impl Pipelines {
    fn new(device: &wgpu::Device) -> Self {
        let step_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("step"),
            entries: &[
                uniform(0),
                storage(1, true),
                storage(2, true),
                storage(3, true),
                storage(4, true),
                storage(5, true),
                storage(6, false),
                storage(7, false),
                storage(8, false),
                storage(9, true),
                storage(10, true),
            ],
        });
        let cut_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("cut"),
            entries: &[
                uniform(0),
                storage(1, true),
                storage(2, false),
                storage(3, true),
                storage(4, false),
                storage(5, false),
            ],
        });
        let module = |name: &str, src: &str| {
            device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(name),
                source: wgpu::ShaderSource::Wgsl(src.into()),
            })
        };
        let obstacle_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("obstacle"),
            entries: &[
                uniform(0),
                storage(1, false),
                storage(2, false),
                storage(3, true),
                storage(4, true),
                storage(5, true),
                storage(6, true),
            ],
        });
        let obstacle_module = module("obstacle.wgsl", &crate::shader_source("obstacle.wgsl"));
        let step_module = module("step.wgsl", &crate::shader_source("step.wgsl"));
        let cut_module = module("cut.wgsl", &crate::shader_source("cut.wgsl"));
        let pipeline =
            |layouts: &[Option<&wgpu::BindGroupLayout>], m: &wgpu::ShaderModule, entry: &str| {
                let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some(entry),
                    bind_group_layouts: layouts,
                    immediate_size: 0,
                });
                device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(entry),
                    layout: Some(&pl),
                    module: m,
                    entry_point: Some(entry),
                    compilation_options: wgpu::PipelineCompilationOptions::default(),
                    cache: None,
                })
            };
        let contact = Arc::new(ContactPipelines::new(device, |layout, m, entry| {
            pipeline(&[Some(layout)], m, entry)
        }));
        let colour_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("vbd colour"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: true,
                    min_binding_size: wgpu::BufferSize::new(16),
                },
                count: None,
            }],
        });
        let vbd = |entry: &str| {
            pipeline(
                &[Some(&step_layout), Some(&colour_layout)],
                &step_module,
                entry,
            )
        };
        Pipelines {
            vbd_begin: vbd("vbd_begin"),
            vbd_sweep: vbd("vbd_sweep"),
            vbd_springs: vbd("vbd_springs"),
            vbd_finish: vbd("vbd_finish"),
            colour_layout,
            contact,
            integrate: pipeline(&[Some(&step_layout)], &step_module, "integrate"),
            integrate_free: pipeline(&[Some(&step_layout)], &step_module, "integrate_free"),
            collide: pipeline(&[Some(&step_layout)], &step_module, "collide"),
            measure: pipeline(&[Some(&step_layout)], &step_module, "measure"),
            passed: pipeline(&[Some(&cut_layout)], &cut_module, "passed"),
            set_masks: pipeline(&[Some(&cut_layout)], &cut_module, "set_masks"),
            hold_back: pipeline(&[Some(&obstacle_layout)], &obstacle_module, "hold_back"),
            obstacle_layout,
            step_layout,
            cut_layout,
        }
    }
}

impl GpuEngine {
    /// A device on `adapter`, its pipelines compiled; buffers come with the first state.
    pub fn new(adapter: &wgpu::Adapter) -> Result<Self, GpuError> {
        let info = adapter.get_info();
        // Take what the adapter offers: big lattices need big storage bindings.
        let limits = adapter.limits();
        if limits.max_storage_buffers_per_shader_stage < STEP_STORAGE_BUFFERS {
            return Err(GpuError::Device {
                adapter: info.name.clone(),
                message: format!(
                    "the step binds {STEP_STORAGE_BUFFERS} storage buffers and the adapter allows {} per shader stage: use --backend cpu",
                    limits.max_storage_buffers_per_shader_stage
                ),
            });
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("sectio"),
            required_features: wgpu::Features::empty(),
            required_limits: limits,
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::Device {
            adapter: info.name.clone(),
            message: e.to_string(),
        })?;
        Self::on_device(device, queue, info)
    }

    /// On a device that already exists (the viewer's, so that it can draw straight from
    /// the engine's buffers). Its uncaptured errors, the renderer's included, become the
    /// engine's errors from now on (wgpu's default would panic).
    pub fn on_device(
        device: wgpu::Device,
        queue: wgpu::Queue,
        info: wgpu::AdapterInfo,
    ) -> Result<Self, GpuError> {
        let errors = crate::error_log(&device, "");
        let pipelines = Pipelines::new(&device);
        let uniform_buffer = |label, size: usize| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: size as u64,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        };
        let step_params = uniform_buffer("step params", std::mem::size_of::<StepParams>());
        let cut_params = uniform_buffer("cut params", std::mem::size_of::<CutParams>());
        let colour_buffer = uniform_buffer("vbd colours", 27 * COLOUR_STRIDE as usize);
        let mut words = vec![0u32; 27 * COLOUR_STRIDE as usize / 4];
        for c in 0..27 {
            let at = c * COLOUR_STRIDE as usize / 4;
            words[at..at + 3].copy_from_slice(&[c as u32 / 9, c as u32 / 3 % 3, c as u32 % 3]);
        }
        queue.write_buffer(&colour_buffer, 0, bytes(&words));
        let colours = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("vbd colours"),
            layout: &pipelines.colour_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &colour_buffer,
                    offset: 0,
                    size: wgpu::BufferSize::new(16),
                }),
            }],
        });
        let engine = GpuEngine {
            colours,
            device,
            queue,
            adapter: info,
            pipelines,
            step_params,
            cut_params,
            buffers: None,
            front: 0,
            pending: None,
            pending_steps: 0,
            last_step_params: None,
            feed: PositionFeed::default(),
            split: false,
            device_flags: Vec::new(),
            forced: Vec::new(),
            steps_since_check: 0,
            checkpoint_at: (0.0, 0),
            checkpoint_reach: 0.0,
            spacing: 0.0,
            inside_estimate: false,
            implicit: false,
            synced: None,
            cut_staging: None,
            obstacles: Vec::new(),
            contacts: None,
            pins_version: 0,
            errors,
        };
        engine.check_errors()?;
        Ok(engine)
    }

    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.adapter
    }

    /// The current positions (x, then y, then z), for drawing. Nothing is submitted, so a
    /// draw may see them one batch of steps late.
    pub fn positions_now(&self) -> Option<wgpu::Buffer> {
        self.buffers.as_ref().map(|b| b.pos[self.front].clone())
    }

    /// A handle that always names [`GpuEngine::positions_now`], for a drawer that hands
    /// the engine to a simulation and cannot ask it any more.
    pub fn position_feed(&self) -> PositionFeed {
        self.feed.clone()
    }

    /// Run each integration as three dispatches, stages 1-2 (`integrate_free`), the walls
    /// (`collide`) and the statistics (`measure`), instead of the fused kernel: the order
    /// constraint and contact kernels are recorded into (before the walls) and tools (after
    /// them). The results are the same (tested).
    pub fn split_stages(&mut self, split: bool) {
        self.split = split;
    }

    fn set_front(&mut self, front: usize) {
        self.front = front;
        self.feed.publish(self.positions_now());
    }

    fn check_errors(&self) -> Result<(), GpuError> {
        let mut errs = self.errors.lock().map_err(|_| GpuError::Device {
            adapter: self.adapter.name.clone(),
            message: "the error log was poisoned".into(),
        })?;
        if errs.is_empty() {
            return Ok(());
        }
        let message = errs.join("; ");
        errs.clear();
        Err(GpuError::Device {
            adapter: self.adapter.name.clone(),
            message,
        })
    }

    fn device_error(&self) -> Result<(), EngineError> {
        self.check_errors()
            .map_err(|e| EngineError::Device(e.to_string()))
    }

    fn buffers(&self) -> Result<&Buffers, EngineError> {
        self.buffers
            .as_ref()
            .ok_or_else(|| EngineError::Device("no state uploaded to the GPU engine yet".into()))
    }

    fn storage_buffer(&self, label: &str, size: u64, extra: wgpu::BufferUsages) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: size.max(16),
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_DST
                | wgpu::BufferUsages::COPY_SRC
                | extra,
            mapped_at_creation: false,
        })
    }

    fn allocate(&self, n: usize, force_slots: usize) -> Buffers {
        let vec3s = (12 * n) as u64;
        let words = (4 * n) as u64;
        let none = wgpu::BufferUsages::empty();
        let pos = [
            self.storage_buffer("pos 0", vec3s, none),
            self.storage_buffer("pos 1", vec3s, none),
        ];
        let vel = [
            self.storage_buffer("vel 0", vec3s, none),
            self.storage_buffer("vel 1", vec3s, none),
        ];
        let checkpoint = [
            self.storage_buffer("checkpoint pos", vec3s, none),
            self.storage_buffer("checkpoint vel", vec3s, none),
        ];
        let alive = self.storage_buffer("alive", words, none);
        let flags = self.storage_buffer("flags", words, none);
        let inv_mass = self.storage_buffer("inverse masses", words, none);
        let shares = self.storage_buffer("spring shares", 3 * words, none);
        let forces = self.storage_buffer(
            "forces",
            (FORCE_SLOT_BYTES * force_slots.max(1)) as u64,
            none,
        );
        let stats = self.storage_buffer("stats", 16, none);
        let candidates = self.storage_buffer("candidates", 2 * words + 4, none);
        // Room for every spring of a plane through the whole lattice, at least.
        let broken_capacity = (n as u32).clamp(FIRST_READ, 1 << 24);
        let broken = self.storage_buffer("broken", 8 + 8 * u64::from(broken_capacity), none);
        let mut b = Buffers {
            n,
            pos,
            vel,
            checkpoint,
            alive,
            flags,
            inv_mass,
            shares,
            forces,
            force_slots: force_slots.max(1),
            stats,
            candidates,
            broken,
            broken_capacity,
            step_groups: Vec::new(),
            cut_groups: Vec::new(),
        };
        self.bind(&mut b);
        b
    }

    /// The bind groups of both orientations of the front/back pairs.
    fn bind(&self, b: &mut Buffers) {
        let step_group = |f: usize| {
            self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("step"),
                layout: &self.pipelines.step_layout,
                entries: &[
                    entry(0, &self.step_params),
                    entry(1, &b.pos[f]),
                    entry(2, &b.vel[f]),
                    entry(3, &b.alive),
                    entry(4, &b.flags),
                    entry(5, &b.forces),
                    entry(6, &b.pos[1 - f]),
                    entry(7, &b.vel[1 - f]),
                    entry(8, &b.stats),
                    entry(9, &b.inv_mass),
                    entry(10, &b.shares),
                ],
            })
        };
        let cut_group = |f: usize| {
            self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("cut"),
                layout: &self.pipelines.cut_layout,
                entries: &[
                    entry(0, &self.cut_params),
                    entry(1, &b.pos[f]),
                    entry(2, &b.alive),
                    entry(3, &b.stats),
                    entry(4, &b.candidates),
                    entry(5, &b.broken),
                ],
            })
        };
        let step_groups = vec![step_group(0), step_group(1)];
        let cut_groups = vec![cut_group(0), cut_group(1)];
        b.step_groups = step_groups;
        b.cut_groups = cut_groups;
    }

    fn encoder(&mut self) -> &mut wgpu::CommandEncoder {
        let device = &self.device;
        self.pending.get_or_insert_with(|| {
            device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("sectio"),
            })
        })
    }

    /// Submit what is recorded.
    fn flush(&mut self) -> Result<(), EngineError> {
        if let Some(enc) = self.pending.take() {
            self.queue.submit(Some(enc.finish()));
        }
        self.pending_steps = 0;
        self.device_error()
    }

    /// Copy `ranges` (buffer, offset, size) into one staging buffer, submit everything
    /// pending, wait, and return the bytes of each range.
    fn read_back(
        &mut self,
        ranges: &[(&wgpu::Buffer, u64, u64)],
    ) -> Result<Vec<Vec<u8>>, EngineError> {
        let total: u64 = ranges.iter().map(|r| r.2).sum();
        let staging = self.staging(total);
        self.read_back_via(&staging, ranges)
    }

    fn staging(&self, size: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("read-back"),
            size: size.max(4),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// [`Self::read_back`] through a given staging buffer (large enough, unmapped).
    fn read_back_via(
        &mut self,
        staging: &wgpu::Buffer,
        ranges: &[(&wgpu::Buffer, u64, u64)],
    ) -> Result<Vec<Vec<u8>>, EngineError> {
        let mut enc = self.pending.take().unwrap_or_else(|| {
            self.device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("read-back"),
                })
        });
        let mut at = 0;
        for &(buffer, offset, size) in ranges {
            enc.copy_buffer_to_buffer(buffer, offset, staging, at, size);
            at += size;
        }
        self.queue.submit(Some(enc.finish()));
        self.pending_steps = 0;
        let out = crate::with_mapped(&self.device, staging, |view| {
            let mut rest = view;
            ranges
                .iter()
                .map(|r| {
                    let (this, next) = rest.split_at(r.2 as usize);
                    rest = next;
                    this.to_vec()
                })
                .collect()
        });
        // A device error says more than the failed mapping it causes.
        self.device_error()?;
        out.map_err(EngineError::Device)
    }

    /// The flag word of particle `i`: its pinned bit, and 1 + its force slot.
    fn flag_word(pinned: bool, slot: Option<usize>) -> u32 {
        let pin = if pinned { FLAG_PINNED } else { 0 };
        pin | slot.map_or(0, |s| (s as u32 + 1) << 8)
    }

    /// Give the particles of `external` their force slots (forces on one particle add up).
    fn set_external(
        &mut self,
        state: &State,
        external: &[ExternalForce],
    ) -> Result<(), EngineError> {
        let n = state.len();
        // Per particle, the sums the kernel needs (see step.wgsl): F, Σk, Σk·t, Σc.
        let mut wanted: Vec<(u32, [f32; 8])> = Vec::new();
        for e in external.iter().filter(|e| (e.particle as usize) < n) {
            let kt = e.target * e.stiffness;
            let add = [
                e.force.x,
                e.force.y,
                e.force.z,
                e.stiffness,
                kt.x,
                kt.y,
                kt.z,
                e.damping,
            ];
            match wanted.iter_mut().find(|w| w.0 == e.particle) {
                Some(w) => {
                    for (a, b) in w.1.iter_mut().zip(add) {
                        *a += b;
                    }
                }
                None => wanted.push((e.particle, add)),
            }
        }
        if wanted == self.forced {
            return Ok(());
        }
        self.flush()?;
        if wanted.len() > self.buffers()?.force_slots {
            let grown = self.allocate_forces(wanted.len().next_power_of_two());
            self.rebind(grown);
        }
        let (forces_buf, flags_buf) = {
            let b = self.buffers()?;
            (b.forces.clone(), b.flags.clone())
        };
        let mut changed: Vec<u32> = self.forced.iter().map(|f| f.0).collect();
        changed.extend(wanted.iter().map(|w| w.0));
        let mut forces = Vec::with_capacity(wanted.len() * 8);
        for (_, f) in &wanted {
            forces.extend(f.map(f32::to_bits));
        }
        if !forces.is_empty() {
            self.queue.write_buffer(&forces_buf, 0, bytes(&forces));
        }
        for i in changed {
            let slot = wanted.iter().position(|w| w.0 == i);
            let word = Self::flag_word(state.flags[i as usize] & flags::HELD != 0, slot);
            if self.device_flags[i as usize] != word {
                self.device_flags[i as usize] = word;
                self.queue
                    .write_buffer(&flags_buf, 4 * u64::from(i), &word.to_le_bytes());
            }
        }
        self.forced = wanted;
        Ok(())
    }

    /// A larger force buffer (the other buffers are kept).
    fn allocate_forces(&self, slots: usize) -> (wgpu::Buffer, usize) {
        let buf = self.storage_buffer(
            "forces",
            (FORCE_SLOT_BYTES * slots) as u64,
            wgpu::BufferUsages::empty(),
        );
        (buf, slots)
    }

    fn rebind(&mut self, (forces, slots): (wgpu::Buffer, usize)) {
        if let Some(mut b) = self.buffers.take() {
            b.forces = forces;
            b.force_slots = slots;
            self.bind(&mut b);
            self.buffers = Some(b);
        }
    }

    /// Read the blow-up flag; an error if it is set.
    /// Make obstacle slot `k` hold `o`: buffers for this lattice, the labels as the cut
    /// left them, the blade where it is now. A changed parameter or label set waits for
    /// the steps already recorded (a queue write takes effect at the next submission).
    /// The contacts' buffers for `candidates`, their list and constants up to date.
    fn prepare_contacts(
        &mut self,
        lattice: &Lattice,
        params: &Params,
        state: &State,
        candidates: &Candidates,
    ) -> Result<ContactDispatch, EngineError> {
        let fits = self
            .contacts
            .as_ref()
            .is_some_and(|c| c.fits(candidates.len()));
        if !fits {
            if let Some(why) = DeviceContacts::refuse(&self.device.limits(), candidates.len()) {
                return Err(EngineError::Device(why));
            }
            self.flush()?;
            let b = self.buffers()?;
            let step = StepBuffers {
                pos: &b.pos,
                vel: &b.vel,
                inv_mass: &b.inv_mass,
                stats: &b.stats,
            };
            let made = DeviceContacts::new(
                &self.device,
                &self.pipelines.contact,
                &step,
                candidates.len(),
            );
            self.contacts = Some(made);
        }
        let pins = self.pins_version;
        // A buffer write lands before every dispatch still unsubmitted: submit the steps
        // recorded with the old list or constants first.
        if self
            .contacts
            .as_ref()
            .is_some_and(|c| c.stale(lattice, params, candidates, pins))
        {
            self.flush()?;
        }
        let (queue, contacts) = (&self.queue, &mut self.contacts);
        let c = contacts
            .as_mut()
            .ok_or_else(|| EngineError::Device("no contact buffers".into()))?;
        Ok(c.prepare(queue, lattice, params, state, candidates, pins))
    }

    fn prepare_obstacle(&mut self, k: usize, o: &Obstacle<'_>, h: f32) -> Result<(), EngineError> {
        let n = self.buffers()?.n;
        if self.obstacles.len() <= k {
            let slot = self.obstacle_slot(n, o.sides.labelled())?;
            self.obstacles.push(slot);
        }
        // One invocation per particle passed, not per particle.
        let dispatch = groups_for(o.sides.labelled());
        let uniform = ObstacleParams::new(o, n, dispatch * WORKGROUP, h);
        let labels = (o.sides.generation(), o.sides.labelled());
        if o.sides.labelled() > self.obstacles[k].capacity {
            // The stroke outgrew the list: new buffers, written below.
            self.flush()?;
            self.obstacles[k] = self.obstacle_slot(n, o.sides.labelled())?;
        }
        self.obstacles[k].dispatch = dispatch;
        let slot = &self.obstacles[k];
        let (stale_params, stale_labels) = (slot.last != Some(uniform), slot.uploaded != labels);
        if stale_params || stale_labels {
            self.flush()?;
            let slot = &mut self.obstacles[k];
            if stale_params {
                self.queue
                    .write_buffer(&slot.params, 0, bytemuck::bytes_of(&uniform));
                slot.last = Some(uniform);
            }
            if stale_labels {
                self.queue
                    .write_buffer(&slot.passed, 0, bytes(&o.sides.passed_words()));
                slot.uploaded = labels;
            }
        }
        Ok(())
    }

    /// Buffers for an obstacle whose list holds at least `passed` particles (room for
    /// twice as many, so a growing stroke reallocates seldom).
    fn obstacle_slot(&self, n: usize, passed: usize) -> Result<ObstacleSlot, EngineError> {
        let capacity = (2 * passed).clamp(1024.min(n.max(1)), n.max(1));
        let b = self.buffers()?;
        let params = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("obstacle params"),
            size: std::mem::size_of::<ObstacleParams>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let passed = self.storage_buffer(
            "obstacle: passed particles",
            4 * capacity as u64,
            wgpu::BufferUsages::empty(),
        );
        let group = |f: usize| {
            self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("obstacle"),
                layout: &self.pipelines.obstacle_layout,
                entries: &[
                    entry(0, &params),
                    entry(1, &b.pos[1 - f]),
                    entry(2, &b.vel[1 - f]),
                    entry(3, &b.inv_mass),
                    entry(4, &b.flags),
                    entry(5, &passed),
                    entry(6, &b.pos[f]),
                ],
            })
        };
        let groups = [group(0), group(1)];
        Ok(ObstacleSlot {
            params,
            passed,
            capacity,
            dispatch: 1,
            groups,
            last: None,
            uploaded: (0, usize::MAX),
        })
    }

    fn check_blow_up(&mut self, state: &mut State) -> Result<(), EngineError> {
        let stats = self.buffers()?.stats.clone();
        let out = self.read_back(&[(&stats, 0, 16)])?;
        self.verdict(&words(&out[0]), state)
    }

    /// After a check: keep a physical state as the new checkpoint; roll an unphysical one
    /// back to the last checkpoint (positions and velocities; springs cut since stay cut)
    /// and say what went wrong.
    fn verdict(&mut self, stats: &[u32], state: &mut State) -> Result<(), EngineError> {
        self.steps_since_check = 0;
        let b = self.buffers()?;
        let (pos, vel, ck, n) = (
            b.pos[self.front].clone(),
            b.vel[self.front].clone(),
            b.checkpoint.clone(),
            b.n,
        );
        let size = (12 * n) as u64;
        let bits = stats[2];
        if bits == 0 {
            let enc = self.encoder();
            enc.copy_buffer_to_buffer(&pos, 0, &ck[0], 0, size);
            enc.copy_buffer_to_buffer(&vel, 0, &ck[1], 0, size);
            self.checkpoint_at = (state.time, state.steps);
            self.checkpoint_reach = stats_reach(stats);
            return Ok(());
        }
        let (time, step) = (state.time, state.steps);
        let since = Some(self.checkpoint_at);
        let stats_buf = self.buffers()?.stats.clone();
        let enc = self.encoder();
        enc.copy_buffer_to_buffer(&ck[0], 0, &pos, 0, size);
        enc.copy_buffer_to_buffer(&ck[1], 0, &vel, 0, size);
        // The checkpoint's reach, as if its last step had not moved it (the blown-up
        // step's longest spring and move must not bound the next cut); the sticky bits
        // cleared. Written with the copies' submission.
        let reach = self.checkpoint_reach;
        self.queue
            .write_buffer(&stats_buf, 0, bytes(&[reach.to_bits(), 0, 0, 0]));
        self.flush()?;
        state.reach = reach;
        (state.time, state.steps) = self.checkpoint_at;
        self.synced = None;
        let (max_move, max_length) = sectio_core::step::instability_bounds(self.spacing);
        let what = if bits & UNSTABLE_NON_FINITE != 0 {
            Instability::NonFinite
        } else if bits & UNSTABLE_RUNAWAY != 0 {
            Instability::Runaway {
                moved: None,
                bound: sectio_core::step::travel_bound(self.spacing),
            }
        } else if bits & UNSTABLE_TOO_FAST != 0 {
            Instability::TooFast {
                moved: None,
                bound: max_move,
            }
        } else {
            Instability::Overstretched {
                length: None,
                bound: max_length,
            }
        };
        Err(BlowUp {
            time,
            step,
            what,
            since,
            inside_estimate: self.inside_estimate,
            implicit: self.implicit,
        }
        .into())
    }

    /// Broken springs as (lower particle, bit), from the whole mask buffer: what the
    /// device cleared that the mirror still has.
    fn read_masks(&mut self) -> Result<Vec<u32>, EngineError> {
        let b = self.buffers()?;
        let (alive, n) = (b.alive.clone(), b.n);
        let out = self.read_back(&[(&alive, 0, (4 * n) as u64)])?;
        Ok(words(&out[0]))
    }
}

fn words(b: &[u8]) -> Vec<u32> {
    b.chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn floats(b: &[u8]) -> Vec<f32> {
    words(b).into_iter().map(f32::from_bits).collect()
}

/// Positions or velocities in the device layout: all x, then all y, then all z.
pub fn vec3s_bytes(v: &sectio_core::Vec3s) -> Vec<u8> {
    let mut out = Vec::with_capacity(12 * v.len());
    for a in [&v.x, &v.y, &v.z] {
        out.extend_from_slice(bytemuck::cast_slice(a));
    }
    out
}

fn fill_vec3s(v: &mut sectio_core::Vec3s, b: &[u8]) {
    let f = floats(b);
    let n = v.len();
    v.x.copy_from_slice(&f[..n]);
    v.y.copy_from_slice(&f[n..2 * n]);
    v.z.copy_from_slice(&f[2 * n..3 * n]);
}

impl Engine for GpuEngine {
    fn describe(&self) -> String {
        format!(
            "gpu: {} ({:?}, {})",
            self.adapter.name,
            self.adapter.backend,
            crate::kind_name(self.adapter.device_type)
        )
    }

    fn backend(&self) -> Backend {
        Backend::Gpu
    }

    fn step(
        &mut self,
        lattice: &Lattice,
        params: &Params,
        state: &mut State,
        external: &[ExternalForce],
        obstacles: &[Obstacle<'_>],
        contacts: Option<&Candidates>,
    ) -> Result<(), EngineError> {
        let n = self.buffers()?.n;
        if n != lattice.len() {
            return Err(EngineError::Device(format!(
                "the GPU holds {n} particles, the lattice has {}",
                lattice.len()
            )));
        }
        self.synced = None;
        self.spacing = lattice.largest_spacing();
        self.inside_estimate = params.inside_stability_estimate(lattice);
        self.implicit = !params.solver.integrator.is_explicit();
        self.set_external(state, external)?;
        let groups = groups_for(n);
        let uniform = StepParams::new(lattice, params, groups * WORKGROUP);
        if self.last_step_params != Some(uniform) {
            self.flush()?;
            self.queue
                .write_buffer(&self.step_params, 0, bytemuck::bytes_of(&uniform));
            self.last_step_params = Some(uniform);
        }
        let integrations = params.solver.integrations;
        let held: Vec<&Obstacle<'_>> = obstacles.iter().filter(|o| o.contact.enabled).collect();
        for (k, o) in held.iter().enumerate() {
            self.prepare_obstacle(k, o, params.solver.h())?;
        }
        let obstacle_groups: Vec<([wgpu::BindGroup; 2], u32)> = self.obstacles[..held.len()]
            .iter()
            .map(|o| (o.groups.clone(), o.dispatch))
            .collect();
        let touching = match contacts {
            Some(c) if c.len() >= 2 => Some(self.prepare_contacts(lattice, params, state, c)?),
            _ => None,
        };
        let contact_pipelines = self.pipelines.contact.clone();
        let mut front = self.front;
        {
            let b = self
                .buffers
                .as_ref()
                .ok_or_else(|| EngineError::Device("no buffers".into()))?;
            let stats = b.stats.clone();
            let step_groups = b.step_groups.clone();
            let p = &self.pipelines;
            let (fused, free, collide, measure) = (
                p.integrate.clone(),
                p.integrate_free.clone(),
                p.collide.clone(),
                p.measure.clone(),
            );
            let split = self.split;
            let vbd = (!params.solver.integrator.is_explicit()).then(|| {
                (
                    [
                        p.vbd_begin.clone(),
                        p.vbd_sweep.clone(),
                        p.vbd_springs.clone(),
                        p.vbd_finish.clone(),
                    ],
                    self.colours.clone(),
                    params.solver.iterations,
                    colour_groups(lattice.dims),
                )
            });
            let hold_back = p.hold_back.clone();
            let enc = self.encoder();
            enc.clear_buffer(&stats, 0, Some(8));
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(if split {
                    "step: forces, integrate | constraints | collisions | tools | measure"
                } else {
                    "step: forces, integrate, collisions (fused)"
                }),
                timestamp_writes: None,
            });
            // After the walls, in the CPU's order: the particle contacts, then the blades.
            let after_walls = |pass: &mut wgpu::ComputePass<'_>, front: usize| {
                if let Some(t) = &touching {
                    t.record(pass, &contact_pipelines, front);
                }
                for (groups_of, dispatch) in &obstacle_groups {
                    pass.set_bind_group(0, &groups_of[front], &[]);
                    pass.set_pipeline(&hold_back);
                    pass.dispatch_workgroups(*dispatch, 1, 1);
                }
            };
            for _ in 0..integrations {
                pass.set_bind_group(0, &step_groups[front], &[]);
                if let Some(([begin, sweep, springs, finish], colours, iterations, per)) = &vbd {
                    // The walls act inside the solve and in the finish.
                    pass.set_bind_group(1, colours, &[0]);
                    pass.set_pipeline(begin);
                    pass.dispatch_workgroups(groups, 1, 1);
                    pass.set_pipeline(sweep);
                    for _ in 0..*iterations {
                        for (c, &g) in per.iter().enumerate() {
                            pass.set_bind_group(1, colours, &[c as u32 * COLOUR_STRIDE as u32]);
                            pass.dispatch_workgroups(g, 1, 1);
                        }
                    }
                    pass.set_pipeline(springs);
                    pass.dispatch_workgroups(groups, 1, 1);
                    pass.set_pipeline(finish);
                    pass.dispatch_workgroups(groups, 1, 1);
                    after_walls(&mut pass, front);
                } else if split {
                    pass.set_pipeline(&free);
                    pass.dispatch_workgroups(groups, 1, 1);
                    // Stage 3 (constraints, contacts) records its dispatches here.
                    pass.set_pipeline(&collide);
                    pass.dispatch_workgroups(groups, 1, 1);
                    // The contacts and the tools (the blades), before the statistics.
                    after_walls(&mut pass, front);
                    pass.set_bind_group(0, &step_groups[front], &[]);
                    pass.set_pipeline(&measure);
                    pass.dispatch_workgroups(groups, 1, 1);
                } else {
                    pass.set_pipeline(&fused);
                    pass.dispatch_workgroups(groups, 1, 1);
                    // The contacts add their moves to the pass's statistics; a blade's
                    // correction never lengthens a particle's move, so they stay bounds.
                    after_walls(&mut pass, front);
                }
                front = 1 - front;
            }
        }
        self.set_front(front);
        state.time += f64::from(params.solver.h()) * f64::from(integrations);
        state.steps += 1;
        self.pending_steps += 1;
        self.steps_since_check += 1;
        if self.pending_steps >= BATCH {
            self.flush()?;
        }
        if self.steps_since_check >= CHECK_EVERY {
            self.check_blow_up(state)?;
        }
        Ok(())
    }

    fn cut(
        &mut self,
        lattice: &Lattice,
        state: &mut State,
        blade_move: BladeMove<'_>,
        sides: &mut SideLabels,
        algorithm: CutAlgorithm,
    ) -> Result<CutReport, EngineError> {
        if !moves_cut(blade_move.from, blade_move.to) {
            return Ok(CutReport::default());
        }
        let b = self.buffers()?;
        let groups = groups_for(b.n);
        let capacity = b.broken_capacity;
        let uniform = CutParams::new(
            lattice,
            &blade_move,
            algorithm,
            groups * WORKGROUP,
            capacity,
        );
        let (candidates, broken, stats) = (b.candidates.clone(), b.broken.clone(), b.stats.clone());
        let group = b.cut_groups[self.front].clone();
        self.queue
            .write_buffer(&self.cut_params, 0, bytemuck::bytes_of(&uniform));
        let passed_pipeline = self.pipelines.passed.clone();
        {
            let enc = self.encoder();
            enc.clear_buffer(&candidates, 0, Some(4));
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("cut: passed"),
                timestamp_writes: None,
            });
            pass.set_bind_group(0, &group, &[]);
            pass.set_pipeline(&passed_pipeline);
            pass.dispatch_workgroups(groups, 1, 1);
        }
        // At most every particle can be passed: the first read never needs more.
        let first_count = FIRST_READ.min(self.buffers()?.n as u32);
        let first = 4 + 8 * u64::from(first_count);
        // The staging buffer of every blade move is kept: one allocation per lattice.
        let staging = match self.cut_staging.take() {
            Some(s) => s,
            None => self.staging(first + 16),
        };
        let out = self.read_back_via(&staging, &[(&candidates, 0, first), (&stats, 0, 16)]);
        // After a failed read-back the buffer may still be mapped: start afresh next time.
        self.cut_staging = out.is_ok().then_some(staging);
        let out = out?;
        let stats = words(&out[1]);
        if stats[2] != 0 {
            // The state was unphysical before this cut: it cuts nothing, and the
            // positions roll back to the last check.
            return Err(self
                .verdict(&stats, state)
                .err()
                .unwrap_or_else(|| EngineError::Device("unstable state lost".into())));
        }
        let head = words(&out[0]);
        let count = head[0];
        let mut list = head[1..1 + 2 * count.min(first_count) as usize].to_vec();
        if count > first_count {
            let rest = 8 * u64::from(count - first_count);
            let more = self.read_back(&[(&candidates, first, rest)])?;
            list.extend(words(&more[0]));
        }
        // The order the CPU finds them in: by particle.
        let mut passed: Vec<Passed> = list
            .chunks_exact(2)
            .map(|w| (w[0], f32::from_bits(w[1])))
            .collect();
        passed.sort_unstable_by_key(|p| p.0);
        // The labels of the crack front and of the passed particles' neighbours come from
        // the mirror's positions: make them current (nothing is read when they are).
        // Measured without this: a box dropped and then cut on the GPU was labelled where
        // it hung before the drop, and ended 4 % of its size from the CPU's run.
        self.sync(state)?;
        let report = label_and_break(lattice, state, blade_move.blade, sides, &passed);
        if report.springs_cut > 0 {
            // The new masks of the particles that lost springs, each once.
            let mut changed: Vec<u32> = report.broken.iter().flat_map(|&(i, j)| [i, j]).collect();
            changed.sort_unstable();
            changed.dedup();
            // In lists the buffer holds; a queue write lands at the next submission, so
            // each list but the last is submitted before the next is written.
            let chunks: Vec<&[u32]> = changed.chunks(capacity as usize).collect();
            for (k, chunk) in chunks.iter().enumerate() {
                let mut words = vec![chunk.len() as u32, 0];
                for &i in chunk.iter() {
                    words.extend([i, state.alive[i as usize]]);
                }
                self.queue.write_buffer(&broken, 0, bytes(&words));
                let set_masks = self.pipelines.set_masks.clone();
                let group = self.buffers()?.cut_groups[self.front].clone();
                {
                    let enc = self.encoder();
                    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                        label: Some("cut: set masks"),
                        timestamp_writes: None,
                    });
                    pass.set_bind_group(0, &group, &[]);
                    pass.set_pipeline(&set_masks);
                    pass.dispatch_workgroups(groups_for(chunk.len()), 1, 1);
                }
                if k + 1 < chunks.len() {
                    self.flush()?;
                }
            }
        }
        Ok(report)
    }

    fn sync(&mut self, state: &mut State) -> Result<(), EngineError> {
        if let Some(result) = &self.synced {
            return result.clone();
        }
        let b = self.buffers()?;
        let (pos, vel, stats, n) = (
            b.pos[self.front].clone(),
            b.vel[self.front].clone(),
            b.stats.clone(),
            b.n,
        );
        let size = (12 * n) as u64;
        let out = self.read_back(&[(&pos, 0, size), (&vel, 0, size), (&stats, 0, 16)])?;
        fill_vec3s(&mut state.pos, &out[0]);
        fill_vec3s(&mut state.vel, &out[1]);
        let s = words(&out[2]);
        state.reach = stats_reach(&s);
        let result = self.verdict(&s, state);
        if result.is_err() {
            // The device holds the checkpoint now: that is the state to report.
            let out = self.read_back(&[(&pos, 0, size), (&vel, 0, size)])?;
            fill_vec3s(&mut state.pos, &out[0]);
            fill_vec3s(&mut state.vel, &out[1]);
            self.synced = Some(Ok(()));
            return result;
        }
        self.synced = Some(result.clone());
        result
    }

    fn upload(&mut self, state: &State) -> Result<(), EngineError> {
        self.synced = None;
        self.flush()?;
        // New buffers may come: the contacts' bind groups would point at the old ones.
        self.contacts = None;
        self.pins_version += 1;
        let n = state.len();
        let limits = self.device.limits();
        let needed = (12 * n) as u64;
        let allowed = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        if needed > allowed {
            return Err(EngineError::Device(format!(
                "{n} particles need {} MB position buffers; the adapter {} allows {} MB: use a coarser spacing (object.step) or --backend cpu",
                needed >> 20,
                self.adapter.name,
                allowed >> 20
            )));
        }
        if self.buffers.as_ref().is_none_or(|b| b.n != n) {
            self.buffers = Some(self.allocate(n, 16));
            self.cut_staging = None;
        }
        // A new state: whatever the obstacles' device copies held is stale.
        self.obstacles.clear();
        self.set_front(0);
        self.forced.clear();
        self.device_flags = state
            .flags
            .iter()
            .map(|f| Self::flag_word(f & flags::HELD != 0, None))
            .collect();
        // The uploaded state is the first checkpoint.
        self.checkpoint_at = (state.time, state.steps);
        self.checkpoint_reach = state.reach;
        self.steps_since_check = 0;
        let b = self.buffers()?;
        let (pos, vel) = (vec3s_bytes(&state.pos), vec3s_bytes(&state.vel));
        for (buffer, bytes) in [
            (&b.pos[0], &pos),
            (&b.vel[0], &vel),
            (&b.checkpoint[0], &pos),
            (&b.checkpoint[1], &vel),
        ] {
            self.queue.write_buffer(buffer, 0, bytes);
        }
        self.queue.write_buffer(&b.alive, 0, bytes(&state.alive));
        self.queue
            .write_buffer(&b.flags, 0, bytes(&self.device_flags));
        self.queue
            .write_buffer(&b.inv_mass, 0, bytemuck::cast_slice(state.inv_mass()));
        self.queue
            .write_buffer(&b.shares, 0, bytes(&state.shares.packed_words()));
        // The reach of the uploaded state, as if its last step had not moved it.
        self.queue
            .write_buffer(&b.stats, 0, bytes(&[state.reach.to_bits(), 0, 0, 0]));
        self.flush()
    }

    fn upload_flags(&mut self, state: &State) -> Result<(), EngineError> {
        self.flush()?;
        self.pins_version += 1;
        for (i, f) in state.flags.iter().enumerate() {
            let slot = self.forced.iter().position(|w| w.0 as usize == i);
            self.device_flags[i] = Self::flag_word(f & flags::HELD != 0, slot);
        }
        let b = self.buffers()?;
        self.queue
            .write_buffer(&b.flags, 0, bytes(&self.device_flags));
        self.flush()
    }

    fn finish(&mut self) -> Result<(), EngineError> {
        self.flush()?;
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| EngineError::Device(format!("waiting for the GPU: {e}")))?;
        self.device_error()
    }

    fn device_masks(&mut self) -> Result<Option<Vec<u32>>, EngineError> {
        self.read_masks().map(Some)
    }
}
