//! Particle contacts on the device (`contact.wgsl`, the method in `sectio_core::contact`):
//! buffers sized for the candidates, their list uploaded when it, the pieces or the pins
//! change (the CPU keeps it from the cut's report, which the GPU's cut reads back
//! anyway), and the dispatches of one solve recorded into the step's compute pass after
//! the walls and before the blades.
//!
//! The table's size only changes how cells share buckets, never the order in which a
//! candidate meets its partners (the 27 cells in order, each cell's candidates in
//! order), so the device may keep a larger table than the CPU's and still gather the same
//! sums.

use sectio_core::contact::{Candidates, MAX_PARTNERS, table_size};
use sectio_core::lattice::Lattice;
use sectio_core::params::Params;
use sectio_core::state::State;

use crate::gpu_engine::{entry, groups_for, storage, uniform};
use crate::uniforms::{ContactParams, WORKGROUP};

/// The kernels of contact.wgsl and their bind group layout.
pub(crate) struct ContactPipelines {
    pub layout: wgpu::BindGroupLayout,
    clear: wgpu::ComputePipeline,
    cells: wgpu::ComputePipeline,
    scan_blocks: wgpu::ComputePipeline,
    scan_sums: wgpu::ComputePipeline,
    scan_add: wgpu::ComputePipeline,
    scatter: wgpu::ComputePipeline,
    sort_buckets: wgpu::ComputePipeline,
    partners: wgpu::ComputePipeline,
    overlaps: wgpu::ComputePipeline,
    solve: wgpu::ComputePipeline,
    apply: wgpu::ComputePipeline,
}

impl ContactPipelines {
    pub fn new(
        device: &wgpu::Device,
        pipeline: impl Fn(&wgpu::BindGroupLayout, &wgpu::ShaderModule, &str) -> wgpu::ComputePipeline,
    ) -> Self {
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("contact"),
            entries: &[
                uniform(0),
                storage(1, false),
                storage(2, false),
                storage(3, true),
                storage(4, true),
                storage(5, true),
                storage(6, false),
                storage(7, false),
                storage(8, false),
                storage(9, false),
                storage(10, false),
            ],
        });
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("contact.wgsl"),
            source: wgpu::ShaderSource::Wgsl(crate::shader_source("contact.wgsl").into()),
        });
        let p = |entry: &str| pipeline(&layout, &module, entry);
        ContactPipelines {
            clear: p("clear"),
            cells: p("cells"),
            scan_blocks: p("scan_blocks"),
            scan_sums: p("scan_sums"),
            scan_add: p("scan_add"),
            scatter: p("scatter"),
            sort_buckets: p("sort_buckets"),
            partners: p("partners"),
            overlaps: p("overlaps"),
            solve: p("solve"),
            apply: p("apply"),
            layout,
        }
    }
}

/// The device side of the contacts: buffers for up to `capacity` candidates.
pub(crate) struct DeviceContacts {
    params: wgpu::Buffer,
    cand: wgpu::Buffer,
    capacity: usize,
    table: usize,
    /// Bind groups by the front pair (inputs in the front, outputs in the back).
    groups: [wgpu::BindGroup; 2],
    count: usize,
    last: Option<ContactParams>,
    /// (candidates' generation, pins' version) of the uploaded list.
    uploaded: (u64, u64),
    /// Keeps the scratch buffers alive with the bind groups.
    _scratch: [wgpu::Buffer; 4],
}

/// What the step needs to record one solve.
pub(crate) struct ContactDispatch {
    group: [wgpu::BindGroup; 2],
    count_groups: u32,
    table_groups: u32,
    clear_groups: u32,
    blocks: u32,
    iterations: u32,
}

/// The buffers of the step that the contacts read and write.
pub(crate) struct StepBuffers<'a> {
    pub pos: &'a [wgpu::Buffer; 2],
    pub vel: &'a [wgpu::Buffer; 2],
    pub inv_mass: &'a wgpu::Buffer,
    pub stats: &'a wgpu::Buffer,
}

/// Candidates the buffers for `candidates` hold: twice as many, so that a growing list
/// reallocates seldom.
fn capacity_for(candidates: usize) -> usize {
    (2 * candidates).max(1024)
}

impl DeviceContacts {
    /// Why the device cannot hold the contacts of `candidates` candidates, if it cannot:
    /// the partner lists' buffer over the binding limit, or a prefix sum of more
    /// workgroups than a dispatch may have.
    pub fn refuse(limits: &wgpu::Limits, candidates: usize) -> Option<String> {
        let capacity = capacity_for(candidates);
        let bytes = 16 * MAX_PARTNERS as u64 * capacity as u64;
        let allowed = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        let blocks = table_size(capacity).div_ceil(WORKGROUP as usize);
        if bytes > allowed {
            Some(format!(
                "the contacts of {candidates} particles need a {} MB partner buffer; the adapter allows {} MB: use --backend cpu, a coarser spacing or [contacts] enabled = false",
                bytes >> 20,
                allowed >> 20
            ))
        } else if blocks > crate::uniforms::MAX_GROUPS as usize {
            Some(format!(
                "the contacts of {candidates} particles need a prefix sum of {blocks} workgroups, more than one dispatch may have: use --backend cpu or [contacts] enabled = false"
            ))
        } else {
            None
        }
    }

    /// Buffers for `candidates` candidates (room for twice as many).
    pub fn new(
        device: &wgpu::Device,
        pipelines: &ContactPipelines,
        step: &StepBuffers<'_>,
        candidates: usize,
    ) -> Self {
        let capacity = capacity_for(candidates);
        let table = table_size(capacity);
        let blocks = table.div_ceil(WORKGROUP as usize);
        let storage = |label: &str, size: usize| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: (size as u64).max(16),
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        };
        let params = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("contact params"),
            size: std::mem::size_of::<ContactParams>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let cand = storage("contact: candidates", 16 * capacity);
        let slot_data = storage("contact: per candidate", 48 * capacity);
        let table_buf = storage("contact: table", 4 * (2 * table + 1 + blocks));
        let order = storage("contact: order, partners, overlaps", 12 * capacity);
        let partner = storage("contact: partners", 16 * MAX_PARTNERS * capacity);
        let group = |f: usize| {
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("contact"),
                layout: &pipelines.layout,
                entries: &[
                    entry(0, &params),
                    entry(1, &step.pos[1 - f]),
                    entry(2, &step.vel[1 - f]),
                    entry(3, &step.pos[f]),
                    entry(4, step.inv_mass),
                    entry(5, &cand),
                    entry(6, &slot_data),
                    entry(7, &table_buf),
                    entry(8, &order),
                    entry(9, &partner),
                    entry(10, step.stats),
                ],
            })
        };
        let groups = [group(0), group(1)];
        DeviceContacts {
            params,
            cand,
            capacity,
            table,
            groups,
            count: 0,
            last: None,
            uploaded: (0, u64::MAX),
            _scratch: [slot_data, table_buf, order, partner],
        }
    }

    /// Whether these buffers hold `candidates`.
    pub fn fits(&self, candidates: usize) -> bool {
        candidates <= self.capacity
    }

    fn uniform(&self, lattice: &Lattice, params: &Params, count: usize) -> ContactParams {
        let stride = groups_for(count) * WORKGROUP;
        ContactParams::new(lattice, params, count, self.table, stride)
    }

    /// Whether [`DeviceContacts::prepare`] will write to the device.
    pub fn stale(
        &self,
        lattice: &Lattice,
        params: &Params,
        candidates: &Candidates,
        pins: u64,
    ) -> bool {
        self.uploaded != (candidates.generation(), pins)
            || self.last != Some(self.uniform(lattice, params, candidates.len()))
    }

    /// Bring the device's list and constants up to date; returns what the step records.
    /// `pins` is the version of the pins (a pinned particle does not give way).
    pub fn prepare(
        &mut self,
        queue: &wgpu::Queue,
        lattice: &Lattice,
        params: &Params,
        state: &State,
        candidates: &Candidates,
        pins: u64,
    ) -> ContactDispatch {
        let list = candidates.list();
        let version = (candidates.generation(), pins);
        if self.uploaded != version {
            let words: Vec<u32> = list
                .iter()
                .flat_map(|&i| {
                    let i = i as usize;
                    let body = lattice.body_of_slab(lattice.coords(i)[0]) as u32;
                    let held = u32::from(state.is_held(i));
                    [i as u32, state.piece[i], body | (held << 8), 0]
                })
                .collect();
            queue.write_buffer(&self.cand, 0, bytemuck::cast_slice(&words));
            self.uploaded = version;
            self.count = list.len();
        }
        let uniform = self.uniform(lattice, params, self.count);
        if self.last != Some(uniform) {
            queue.write_buffer(&self.params, 0, bytemuck::bytes_of(&uniform));
            self.last = Some(uniform);
        }
        let blocks = self.table.div_ceil(WORKGROUP as usize);
        ContactDispatch {
            group: self.groups.clone(),
            count_groups: groups_for(self.count),
            table_groups: groups_for(self.table),
            clear_groups: groups_for(2 * self.table + 1 + blocks),
            blocks: blocks as u32,
            iterations: params.contacts.iterations.max(1),
        }
    }
}

impl ContactDispatch {
    /// Record one solve, reading the integration's start from the `front` pair.
    pub fn record(&self, pass: &mut wgpu::ComputePass<'_>, p: &ContactPipelines, front: usize) {
        pass.set_bind_group(0, &self.group[front], &[]);
        let mut run = |pipeline: &wgpu::ComputePipeline, groups: u32| {
            pass.set_pipeline(pipeline);
            pass.dispatch_workgroups(groups, 1, 1);
        };
        run(&p.clear, self.clear_groups);
        run(&p.cells, self.count_groups);
        run(&p.scan_blocks, self.blocks);
        run(&p.scan_sums, 1);
        run(&p.scan_add, self.blocks);
        run(&p.scatter, self.count_groups);
        run(&p.sort_buckets, self.table_groups);
        run(&p.partners, self.count_groups);
        for _ in 0..self.iterations {
            run(&p.overlaps, self.count_groups);
            run(&p.solve, self.count_groups);
            run(&p.apply, self.count_groups);
        }
    }
}
