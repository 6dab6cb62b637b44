//! The pair table and the neighbour search that fills it.
//!
//! The table holds every pair `i < j` whose gap is below `d_crit + skin`, sorted by
//! `(i, j)`, with its state (bond intact, tangential displacement `xi`). Each disc
//! keeps the position it was last searched at (its reference), and a pair left out
//! of the table had a gap above `d_crit + skin` between the references of its discs.
//! Its gap can shrink by at most the sum of its two discs' displacements since then,
//! so while the two largest displacements add up to no more than the skin, no pair
//! can come within `d_crit` unseen. Once they do, the discs that moved more than a
//! quarter of the skin are searched again ([`NeighborSearch::refresh`]): up to 64 discs
//! thrown off a failing sample alone, in the cells around them; the whole table from
//! a cell grid otherwise. The state is carried across a rebuild by merging the two
//! sorted lists. Which pairs beyond `d_crit` the table also holds changes no force
//! and no sum (the engine's tests check this bit for bit), so the skin and the
//! searches set the cost of a step, never its result.
//!
//! The particles are cut into blocks of [`block_len`] discs (one block below
//! [`PARALLEL_MIN`], at most [`MAX_BLOCKS`]). A block owns the pairs whose i it holds, a contiguous run of
//! the sorted table, and adds their forces into its own discs as it goes, in pair
//! order. A pair whose j lies in a later block is a *cross pair*: its force on j is
//! parked in a slot of its own and added when j is moved (after every block is
//! done with the step's pairs), so no two blocks ever write the same disc and the
//! sums do not depend on the number of threads.

use crate::particles::Particles;

/// The flat pair table.
#[derive(Debug, Clone, Default)]
pub struct Contacts {
    pub i: Vec<u32>,
    pub j: Vec<u32>,
    /// Bond intact.
    pub bonded: Vec<bool>,
    /// Tangential spring displacement, m.
    pub xi: Vec<f64>,
    /// Force on i (global frame), N; the force on j is its negative. Written on
    /// the last step of every `Engine::run` (and by `Engine::step`), the step
    /// whose state the stress and the pictures read; the steps between skip
    /// the two stores (at a million discs, a sixth of the step's memory traffic).
    /// Zero after a rebuild until then.
    pub fx: Vec<f64>,
    pub fy: Vec<f64>,
    /// The pairs of block b are `block_pairs[b]..block_pairs[b + 1]`.
    pub block_pairs: Vec<u32>,
    /// The number of discs the blocks were cut for.
    pub block_discs: usize,
    /// The cross-pair slots filled by block b are `block_cross[b]..block_cross[b + 1]`,
    /// one per cross pair in pair order.
    pub block_cross: Vec<u32>,
    /// Force on j (N) and torque on j (N m) of every cross pair, of the last step.
    pub cross_fx: Vec<f64>,
    pub cross_fy: Vec<f64>,
    pub cross_torque: Vec<f64>,
    /// The cross slots that act on particle p are
    /// `cross_of[cross_start[p]..cross_start[p + 1]]`, in pair order (empty when
    /// there is no cross pair).
    pub cross_start: Vec<u32>,
    pub cross_of: Vec<u32>,
}

impl Contacts {
    /// Number of pairs in the table.
    pub fn len(&self) -> usize {
        self.i.len()
    }

    /// True when the table is empty.
    pub fn is_empty(&self) -> bool {
        self.i.is_empty()
    }

    /// Empties the table, keeping its buffers.
    pub fn clear(&mut self) {
        self.i.clear();
        self.j.clear();
        self.bonded.clear();
        self.xi.clear();
        self.fx.clear();
        self.fy.clear();
        self.block_pairs.clear();
        self.block_cross.clear();
        self.cross_fx.clear();
        self.cross_fy.clear();
        self.cross_torque.clear();
        self.cross_start.clear();
        self.cross_of.clear();
    }

    /// Number of intact bonds.
    pub fn bonds(&self) -> usize {
        self.bonded.iter().filter(|&&b| b).count()
    }
}

/// The search settings and each disc's reference position (where it was last
/// searched: at the last rebuild, or by a partial search since). The cell grid
/// of a rebuild lives only during it (18 bytes a disc that a step never reads);
/// the partial searches keep one of their own, of the references, until the next
/// rebuild (8 bytes a disc or so).
#[derive(Debug, Clone, Default)]
pub struct NeighborSearch {
    /// Verlet skin, m.
    pub skin: f64,
    /// Largest gap at which a pair is kept besides the skin (d_crit), m.
    pub reach: f64,
    x_ref: Vec<f64>,
    y_ref: Vec<f64>,
    /// How many rebuilds of the whole table so far.
    pub rebuilds: u64,
    /// How many searches of a few fast discs alone so far ([`NeighborSearch::refresh`]).
    pub partial_searches: u64,
    /// Most discs a refresh searches again alone (more, and it rebuilds the table);
    /// [`MAX_FAST`] by default, 0 to rebuild every time.
    pub max_fast: usize,
    /// Pairs the partial searches have added since the last rebuild.
    added: usize,
    /// The references in cells, made by the first partial search after a rebuild.
    grid: Option<CellGrid>,
    /// The discs searched again since the grid was made, sorted: their references
    /// have left the cells the grid holds them in.
    moved: Vec<u32>,
}

/// Most discs [`NeighborSearch::refresh`] searches again alone. Each is compared with
/// the discs in the cells around it and with the discs searched again since the
/// last rebuild.
pub const MAX_FAST: usize = 64;

/// Most discs searched again since the grid of the partial searches was made
/// before a refresh rebuilds the table (each fast disc is compared with every one
/// of them).
pub const MAX_MOVED: usize = 256;

impl NeighborSearch {
    /// A search with skin `skin` (m) keeping pairs with gaps up to `reach + skin`.
    pub fn new(skin: f64, reach: f64) -> Self {
        NeighborSearch {
            skin,
            reach,
            max_fast: MAX_FAST,
            ..Default::default()
        }
    }

    /// Brings the table up to date once [`NeighborSearch::needs_rebuild`] says so.
    /// When at most [`NeighborSearch::max_fast`] discs have moved more than a quarter of the
    /// skin since they were last searched, only they are searched again, against the
    /// references of all the others (those in the cells around each, and those
    /// searched again since the cells were made): every other disc has moved a
    /// quarter of the skin at most, so no two of them can close the skin between
    /// them, and half the skin is left before the next search (with only the discs
    /// beyond half the skin searched again, the next search came within a step or
    /// two). A fast disc's pairs
    /// not yet in the table join it, unbonded and at rest, as a rebuild would have
    /// added them; pairs that moved apart stay until the next rebuild (they are open,
    /// which changes no bit). Otherwise, once the searches have added more than a
    /// sixteenth of the table, or once more than [`MAX_MOVED`] discs have been
    /// searched again, the whole table is rebuilt ([`NeighborSearch::rebuild`]).
    /// Returns the bonded pairs a rebuild dropped (see there).
    pub fn refresh(&mut self, p: &Particles, c: &mut Contacts) -> Vec<(u32, u32)> {
        let n = p.len();
        if self.x_ref.len() == n
            && self.added <= c.len() / 16 + 64
            && self.moved.len() <= MAX_MOVED
            && self.max_fast > 0
        {
            let quarter_sq = self.skin * self.skin / 16.0;
            let mut fast = Vec::new();
            for k in 0..n {
                let (dx, dy) = (p.x[k] - self.x_ref[k], p.y[k] - self.y_ref[k]);
                let d2 = dx * dx + dy * dy;
                // a NaN counts as fast: it goes on to the rebuild and the health checks
                if d2 > quarter_sq || d2.is_nan() {
                    fast.push(k);
                    if fast.len() > self.max_fast {
                        break;
                    }
                }
            }
            if !fast.is_empty() && fast.len() <= self.max_fast {
                self.search_again(p, c, &fast);
                return Vec::new();
            }
        }
        self.rebuild(p, c)
    }

    /// Searches the discs `fast` again at their current positions (see
    /// [`NeighborSearch::refresh`]): each becomes its own reference and is compared with
    /// the references of all the discs that can be within reach of it: those in the
    /// 3 x 3 cells around it of a grid of the references, and those searched again
    /// since the grid was made (listed in `moved`, their references out of their
    /// cells). On the bonded 4096-disc lattice (`cargo bench -p rockdem --bench
    /// neighbors`) a search of 1, 8 or 64 discs took 8–11, 10–13 and 44–45 µs
    /// against 15–18, 65–94 and 650–840 µs when each disc was compared with every
    /// other; a rebuild takes 350–600 µs.
    fn search_again(&mut self, p: &Particles, c: &mut Contacts, fast: &[usize]) {
        self.partial_searches += 1;
        let mut new_pairs: Vec<(u32, u32)> = Vec::new();
        for &f in fast {
            self.x_ref[f] = p.x[f];
            self.y_ref[f] = p.y[f];
        }
        // The grid of the references is made at the first partial search after a
        // rebuild (not kept from the rebuild itself: at a million discs that would
        // add 10 bytes a disc to the peak memory) and kept until the next one; the
        // discs searched again after it is made are listed as moved.
        if self.grid.is_none() {
            self.grid = Some(CellGrid::new(&self.x_ref, &self.y_ref, self.cutoff(p)).0);
        } else {
            self.moved.extend(fast.iter().map(|&f| f as u32));
            self.moved.sort_unstable();
            self.moved.dedup();
        }
        let grid = self.grid.as_ref().expect("made above");
        for &f in fast {
            let (xf, yf, af) = (self.x_ref[f], self.y_ref[f], p.radius[f]);
            // the discs whose references are still in the cells around f's, and
            // those searched again since the grid was made, wherever they are
            let near = grid.rows_near(xf, yf).flatten().chain(&self.moved);
            for j in near.map(|&j| j as usize) {
                let (dx, dy) = (xf - self.x_ref[j], yf - self.y_ref[j]);
                let reach = af + p.radius[j] + self.reach + self.skin;
                if j != f && dx * dx + dy * dy < reach * reach {
                    let (a, b) = (f.min(j) as u32, f.max(j) as u32);
                    // the table is sorted by (i, j): the run of i = a, then j = b in it
                    let run = c.i.partition_point(|&x| x < a)..c.i.partition_point(|&x| x <= a);
                    if c.j[run].binary_search(&b).is_err() {
                        new_pairs.push((a, b));
                    }
                }
            }
        }
        if new_pairs.is_empty() {
            return;
        }
        // two fast discs near each other find their pair twice
        new_pairs.sort_unstable();
        new_pairs.dedup();
        self.added += new_pairs.len();
        let m = c.len() + new_pairs.len();
        let (mut i, mut j) = (Vec::with_capacity(m), Vec::with_capacity(m));
        let (mut bonded, mut xi) = (Vec::with_capacity(m), Vec::with_capacity(m));
        let mut fresh = new_pairs.into_iter().peekable();
        for k in 0..c.len() {
            while let Some(&(a, b)) = fresh.peek().filter(|&&q| q < (c.i[k], c.j[k])) {
                i.push(a);
                j.push(b);
                bonded.push(false);
                xi.push(0.0);
                fresh.next();
            }
            i.push(c.i[k]);
            j.push(c.j[k]);
            bonded.push(c.bonded[k]);
            xi.push(c.xi[k]);
        }
        for (a, b) in fresh {
            i.push(a);
            j.push(b);
            bonded.push(false);
            xi.push(0.0);
        }
        (c.i, c.j, c.bonded, c.xi) = (i, j, bonded, xi);
        // as after a rebuild: no pair force until the next step writes them
        c.fx = vec![0.0; m];
        c.fy = vec![0.0; m];
        build_blocks(p.len(), c);
    }

    /// The widest distance between the centres of two discs that the table keeps:
    /// two of the largest radii, the reach and the skin.
    fn cutoff(&self, p: &Particles) -> f64 {
        let a_max = p.radius.iter().cloned().fold(0.0, f64::max);
        2.0 * a_max + self.reach + self.skin
    }

    /// True when the table must be rebuilt before the next step: the largest and
    /// the second largest squared displacement from the discs' references add up
    /// to more than the skin (`sqrt(max_sq) + sqrt(second_sq) > skin`). Against the
    /// usual half-skin test on the largest alone, a single fast disc (one thrown
    /// off a failing sample) triggers half as many rebuilds.
    pub fn needs_rebuild(&self, max_sq: f64, second_sq: f64) -> bool {
        max_sq.sqrt() + second_sq.sqrt() > self.skin
    }

    /// Each disc's reference position, where it was last searched.
    pub fn reference(&self) -> (&[f64], &[f64]) {
        (&self.x_ref, &self.y_ref)
    }

    /// Rebuilds the pair table from the current positions, keeping the state of pairs
    /// that stay in it. A pair leaves it only when its gap exceeds `reach + skin`.
    /// For an unbonded pair that loses nothing; a bonded pair can only leave if its
    /// discs jumped apart by more than the skin within one step (a run going
    /// unstable): such pairs are returned, since by the law they broke in tension.
    pub fn rebuild(&mut self, p: &Particles, c: &mut Contacts) -> Vec<(u32, u32)> {
        let mut dropped = Vec::new();
        let n = p.len();
        self.rebuilds += 1;
        self.added = 0;
        // the partial searches' grid and list of moved discs are of the old
        // references: the next partial search makes them anew
        self.grid = None;
        self.moved.clear();
        self.x_ref.clear();
        self.x_ref.extend_from_slice(&p.x);
        self.y_ref.clear();
        self.y_ref.extend_from_slice(&p.y);
        // The last step's pair forces are dead (the next contact pass writes them
        // anew): free them before the new table is built, so that the peak memory
        // of a rebuild is two tables of pair states, not two whole tables.
        c.fx = Vec::new();
        c.fy = Vec::new();
        c.cross_fx = Vec::new();
        c.cross_fy = Vec::new();
        c.cross_torque = Vec::new();
        let capacity = c.len() + c.len() / 16 + 16;
        let mut new = Contacts {
            i: Vec::with_capacity(capacity),
            j: Vec::with_capacity(capacity),
            bonded: Vec::with_capacity(capacity),
            xi: Vec::with_capacity(capacity),
            ..Contacts::default()
        };
        if n == 0 {
            build_blocks(n, &mut new);
            *c = new;
            return dropped;
        }
        let (grid, cell_of) = CellGrid::new(&p.x, &p.y, self.cutoff(p));
        let mut scratch: Vec<u32> = Vec::new();

        let mut old = 0usize;
        for (i, &cell) in cell_of.iter().enumerate() {
            // every disc of the 3 x 3 cells is a candidate; the kept ones are
            // written without a branch (which would be mispredicted on about half
            // of them): each overwrites the slot until one is kept
            let mut runs: [&[u32]; 3] = [&[]; 3];
            for (slot, run) in runs.iter_mut().zip(grid.rows_around(cell)) {
                *slot = run;
            }
            let total: usize = runs.iter().map(|r| r.len()).sum();
            scratch.clear();
            scratch.resize(total + 1, 0);
            let mut kept = 0;
            for run in runs {
                for &jj in run {
                    let j = jj as usize;
                    let ddx = p.x[i] - p.x[j];
                    let ddy = p.y[i] - p.y[j];
                    let reach = p.radius[i] + p.radius[j] + self.reach + self.skin;
                    scratch[kept] = jj;
                    kept += usize::from((j > i) & (ddx * ddx + ddy * ddy < reach * reach));
                }
            }
            scratch.truncate(kept);
            scratch.sort_unstable();
            for &jj in &scratch {
                // advance the old list to (i, jj), carrying the state of a matching pair
                let key = ((i as u64) << 32) | jj as u64;
                while old < c.len() && (((c.i[old] as u64) << 32) | c.j[old] as u64) < key {
                    if c.bonded[old] {
                        dropped.push((c.i[old], c.j[old]));
                    }
                    old += 1;
                }
                let (bonded, xi) = if old < c.len() && c.i[old] as usize == i && c.j[old] == jj {
                    old += 1;
                    (c.bonded[old - 1], c.xi[old - 1])
                } else {
                    (false, 0.0)
                };
                new.i.push(i as u32);
                new.j.push(jj);
                new.bonded.push(bonded);
                new.xi.push(xi);
            }
        }
        drop((grid, cell_of, scratch));
        let m = new.i.len();
        dropped.extend(
            (old..c.len())
                .filter(|&k| c.bonded[k])
                .map(|k| (c.i[k], c.j[k])),
        );
        // the old table goes before the new one's force arrays are made
        *c = Contacts::default();
        // The first rebuild starts from an empty table, so its arrays grew by
        // doubling and hold up to twice the pairs (at a million discs, 38 bytes
        // a disc of slack): give it back before the force arrays are made.
        trim(&mut new.i);
        trim(&mut new.j);
        trim(&mut new.bonded);
        trim(&mut new.xi);
        new.fx.resize(m, 0.0);
        new.fy.resize(m, 0.0);
        build_blocks(n, &mut new);
        *c = new;
        dropped
    }
}

/// A cell grid over the positions `xs, ys`: square cells a hair wider than
/// `cutoff` (wider still where a scattered sample would need more than `4 n + 16`
/// of them), and the discs of each as one list in cell order. Any two of these
/// positions closer than `cutoff` lie in the same cell or in two neighbouring
/// ones (a hair wider, so that the rounding of `(x - x_min) / cell` cannot put
/// two such positions two cells apart).
#[derive(Debug, Clone)]
struct CellGrid {
    x_min: f64,
    y_min: f64,
    cell: f64,
    nx: usize,
    ny: usize,
    /// The discs of cell `cy * nx + cx` are `items[start[k]..start[k + 1]]`.
    start: Vec<u32>,
    items: Vec<u32>,
}

impl CellGrid {
    /// The grid, and the cell of each position.
    fn new(xs: &[f64], ys: &[f64], cutoff: f64) -> (Self, Vec<u32>) {
        let n = xs.len();
        // the extent of the finite positions (a disc gone to infinity or NaN, which
        // the health checks stop, goes to a cell at the edge instead)
        let (mut x_min, mut x_max, mut y_min, mut y_max) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for k in 0..n {
            if xs[k].is_finite() && ys[k].is_finite() {
                x_min = x_min.min(xs[k]);
                x_max = x_max.max(xs[k]);
                y_min = y_min.min(ys[k]);
                y_max = y_max.max(ys[k]);
            }
        }
        let mut cell = cutoff * (1.0 + 1e-9);
        let cells_for = |cell: f64| {
            let nx = ((x_max - x_min) / cell).floor() as usize + 1;
            let ny = ((y_max - y_min) / cell).floor() as usize + 1;
            (nx, ny)
        };
        let (mut nx, mut ny) = cells_for(cell);
        while (nx as f64) * (ny as f64) > 4.0 * n as f64 + 16.0 {
            cell *= 2.0;
            (nx, ny) = cells_for(cell);
        }
        let mut grid = CellGrid {
            x_min,
            y_min,
            cell,
            nx,
            ny,
            start: vec![0u32; nx * ny + 1],
            items: vec![0u32; n],
        };
        // `cell_at` for the finite positions, which lie at or above the minimum (the
        // conversion truncates, which is the floor there, and takes NaN to 0)
        let cell_of: Vec<u32> = (0..n)
            .map(|k| {
                let cx = ((xs[k] - x_min) / cell) as usize;
                let cy = ((ys[k] - y_min) / cell) as usize;
                (cy.min(ny - 1) * nx + cx.min(nx - 1)) as u32
            })
            .collect();
        for &cc in &cell_of {
            grid.start[cc as usize + 1] += 1;
        }
        for k in 0..nx * ny {
            grid.start[k + 1] += grid.start[k];
        }
        let mut fill = grid.start.clone();
        for (k, &cc) in cell_of.iter().enumerate() {
            let cc = cc as usize;
            grid.items[fill[cc] as usize] = k as u32;
            fill[cc] += 1;
        }
        (grid, cell_of)
    }

    /// The cell of a position, as whole numbers in floating point (outside the
    /// grid for a position outside its extent; NaN for a NaN position).
    fn cell_at(&self, x: f64, y: f64) -> (f64, f64) {
        (
            ((x - self.x_min) / self.cell).floor(),
            ((y - self.y_min) / self.cell).floor(),
        )
    }

    /// The discs of the 3 x 3 cells around the cell of position `(x, y)` that lie
    /// in the grid (none for a position two cells or more outside it, or NaN).
    fn rows_near(&self, x: f64, y: f64) -> impl Iterator<Item = &[u32]> {
        let (cx, cy) = self.cell_at(x, y);
        // the range of cells c - 1 ..= c + 1 within 0 ..= last (empty when it misses)
        let span = |c: f64, len: usize| {
            let (lo, hi) = (c - 1.0, (c + 1.0).min((len - 1) as f64));
            // a NaN fails `lo <= hi` (`min` gives `hi` a number)
            if hi >= 0.0 && lo <= hi {
                (lo.max(0.0) as usize, hi as usize)
            } else {
                (1, 0)
            }
        };
        let (xs, ys) = (span(cx, self.nx), span(cy, self.ny));
        // no row when no column
        self.rows(xs, if xs.0 <= xs.1 { ys } else { (1, 0) })
    }

    /// The discs of the 3 x 3 cells around cell `c` of the grid (fewer at its edge).
    fn rows_around(&self, c: u32) -> impl Iterator<Item = &[u32]> {
        let c = c as usize;
        let (cx, cy) = (c % self.nx, c / self.nx);
        let span = |c: usize, len: usize| (c.max(1) - 1, (c + 1).min(len - 1));
        self.rows(span(cx, self.nx), span(cy, self.ny))
    }

    /// The discs of the cells `x0..=x1` by `y0..=y1`, as one run of `items` per
    /// row of cells (a row's cells are adjacent in it).
    fn rows(
        &self,
        (x0, x1): (usize, usize),
        (y0, y1): (usize, usize),
    ) -> impl Iterator<Item = &[u32]> {
        (y0..=y1).map(move |yy| {
            let (a, b) = (yy * self.nx + x0, yy * self.nx + x1);
            &self.items[self.start[a] as usize..self.start[b + 1] as usize]
        })
    }
}

/// Gives back the capacity of `v` beyond its length plus an eighth.
fn trim<T>(v: &mut Vec<T>) {
    if v.capacity() > v.len() + v.len() / 8 + 64 {
        v.shrink_to_fit();
    }
}

/// Below this many particles the step runs as one block on the calling thread
/// (the parallel bookkeeping would cost more than it saves).
pub const PARALLEL_MIN: usize = 8192;
/// Fewest discs in a block above [`PARALLEL_MIN`].
pub const MIN_BLOCK: usize = 4096;
/// Most blocks: above 64 * 4096 discs the blocks grow instead, so that few pairs
/// cross a block boundary (a block of a row-ordered sample is a band of rows).
pub const MAX_BLOCKS: usize = 64;

/// Discs per block for a sample of `n`: a function of `n` only, so that the sums
/// do not depend on the number of threads. Above [`PARALLEL_MIN`] a whole number
/// of the particle pass's chunks ([`crate::engine::CHUNK`]), so that each block
/// moves whole chunks of its discs.
pub fn block_len(n: usize) -> usize {
    if n < PARALLEL_MIN {
        n.max(1)
    } else {
        MIN_BLOCK
            .max(n.div_ceil(MAX_BLOCKS))
            .next_multiple_of(crate::engine::CHUNK)
    }
}

/// Cuts the sorted table into the blocks of [`block_len`] and lists the cross
/// pairs.
///
/// # Panics
/// If the table is not sorted by `(i, j)` with `i < j < n` for every pair: the
/// engine's blocks rest on it (each block's pairs read discs of its own and, as
/// j, of later blocks only).
pub fn build_blocks(n: usize, c: &mut Contacts) {
    for k in 0..c.len() {
        let (i, j) = (c.i[k], c.j[k]);
        assert!(
            i < j && (j as usize) < n && (k == 0 || (c.i[k - 1], c.j[k - 1]) < (i, j)),
            "pair {k} ({i}, {j}): the table must be sorted, with i < j < {n}"
        );
    }
    c.block_discs = n;
    let len = block_len(n);
    let blocks = n.div_ceil(len);
    let block_of = |p: u32| p as usize / len;
    c.block_pairs.clear();
    c.block_cross.clear();
    c.cross_of.clear();
    c.cross_start.clear();
    // pairs are sorted by i: each block's pairs are one run
    let mut k = 0;
    let mut cross = 0u32;
    for b in 0..blocks {
        c.block_pairs.push(k as u32);
        c.block_cross.push(cross);
        while k < c.len() && block_of(c.i[k]) == b {
            if block_of(c.j[k]) != b {
                cross += 1;
            }
            k += 1;
        }
    }
    c.block_pairs.push(k as u32);
    c.block_cross.push(cross);
    let m = cross as usize;
    c.cross_fx.clear();
    c.cross_fx.resize(m, 0.0);
    c.cross_fy.clear();
    c.cross_fy.resize(m, 0.0);
    c.cross_torque.clear();
    c.cross_torque.resize(m, 0.0);
    if m == 0 {
        return;
    }
    c.cross_start.resize(n + 1, 0);
    for k in 0..c.len() {
        if block_of(c.i[k]) != block_of(c.j[k]) {
            c.cross_start[c.j[k] as usize + 1] += 1;
        }
    }
    for p in 0..n {
        c.cross_start[p + 1] += c.cross_start[p];
    }
    let mut fill = c.cross_start[..n].to_vec();
    c.cross_of.resize(m, 0);
    let mut slot = 0u32;
    for k in 0..c.len() {
        let j = c.j[k] as usize;
        if block_of(c.i[k]) != block_of(j as u32) {
            c.cross_of[fill[j] as usize] = slot;
            fill[j] += 1;
            slot += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::particles::{Disc, Particles};
    use rand::{Rng, SeedableRng};

    fn brute_force(p: &Particles, reach: f64) -> Vec<(u32, u32)> {
        let mut v = vec![];
        for i in 0..p.len() {
            for j in i + 1..p.len() {
                let d = ((p.x[i] - p.x[j]).powi(2) + (p.y[i] - p.y[j]).powi(2)).sqrt();
                if d < p.radius[i] + p.radius[j] + reach {
                    v.push((i as u32, j as u32));
                }
            }
        }
        v
    }

    #[test]
    fn a_table_built_from_nothing_holds_little_more_than_its_pairs() {
        // a triangular lattice: three pairs a disc, so the arrays of a table
        // grown by doubling from empty would hold up to twice that
        let (cols, rows) = (120, 100);
        let discs: Vec<Disc> = (0..rows)
            .flat_map(|r| {
                (0..cols).map(move |c| Disc {
                    x: 1.0 + 2.0 * c as f64 + if r % 2 == 1 { 1.0 } else { 0.0 },
                    y: 1.0 + r as f64 * 3f64.sqrt(),
                    r: 1.0,
                })
            })
            .collect();
        let p = Particles::from_discs(&discs, 1.0, 1.0);
        let mut c = Contacts::default();
        NeighborSearch::new(0.1, 0.0).rebuild(&p, &mut c);
        let m = c.len();
        let interior = 3 * cols * rows - 2 * cols - 2 * rows;
        assert!(
            m.abs_diff(interior) <= 2,
            "{m} pairs against about {interior}"
        );
        let slack = m / 8 + 64;
        assert!(c.i.capacity() <= m + slack, "i: {} for {m}", c.i.capacity());
        assert!(c.j.capacity() <= m + slack, "j: {} for {m}", c.j.capacity());
        assert!(c.bonded.capacity() <= m + slack);
        assert!(c.xi.capacity() <= m + slack);
        assert!(c.fx.capacity() <= m + slack && c.fy.capacity() <= m + slack);
    }

    /// 600 discs of radii 2 to 5 m scattered at random over 400 x 300 m.
    fn scattered_discs(seed: u64) -> Particles {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let discs: Vec<Disc> = (0..600)
            .map(|_| Disc {
                x: rng.gen_range(0.0..400.0),
                y: rng.gen_range(0.0..300.0),
                r: rng.gen_range(2.0..5.0),
            })
            .collect();
        Particles::from_discs(&discs, 1.0, 1.0)
    }

    #[test]
    fn grid_finds_exactly_the_brute_force_pairs_and_keeps_state() {
        let mut p = scattered_discs(7);
        let mut ns = NeighborSearch::new(0.5, 0.2);
        let mut c = Contacts::default();
        assert!(ns.rebuild(&p, &mut c).is_empty());
        let got: Vec<(u32, u32)> = c.i.iter().cloned().zip(c.j.iter().cloned()).collect();
        assert_eq!(got, brute_force(&p, 0.7));
        // mark some state, move a little, rebuild: state follows the pair
        // (bonds only where the gap is within the reach, as bonding makes them)
        for k in (0..c.len()).step_by(3) {
            let (i, j) = (c.i[k] as usize, c.j[k] as usize);
            let gap = ((p.x[i] - p.x[j]).powi(2) + (p.y[i] - p.y[j]).powi(2)).sqrt()
                - p.radius[i]
                - p.radius[j];
            c.bonded[k] = gap <= 0.2;
            c.xi[k] = k as f64;
        }
        let marked: Vec<(u32, u32, f64)> = (0..c.len())
            .filter(|&k| c.bonded[k])
            .map(|k| (c.i[k], c.j[k], c.xi[k]))
            .collect();
        for k in 0..p.len() {
            p.x[k] += 0.01 * (k % 7) as f64;
        }
        assert!(ns.rebuild(&p, &mut c).is_empty(), "no bond lost");
        for (i, j, xi) in marked {
            let k = (0..c.len()).find(|&k| c.i[k] == i && c.j[k] == j).unwrap();
            assert!(c.bonded[k]);
            assert_eq!(c.xi[k], xi);
        }
        // one block below PARALLEL_MIN: every pair belongs to it, none crosses
        assert_eq!(c.block_pairs, vec![0, c.len() as u32]);
        assert!(c.cross_fx.is_empty() && c.cross_start.is_empty());
    }

    /// Discs moved far (out of the cells the grid holds them in, and out of the
    /// grid) and searched again alone: after every refresh the table holds every
    /// pair within reach, including the pairs of two discs that were both moved
    /// since the grid was made.
    #[test]
    fn discs_searched_again_find_every_pair_in_their_cells_and_among_the_moved() {
        let mut p = scattered_discs(3);
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        let mut ns = NeighborSearch::new(0.5, 0.2);
        let mut c = Contacts::default();
        ns.rebuild(&p, &mut c);
        let holds_every_pair = |p: &Particles, c: &Contacts, what: &str| {
            let table: std::collections::HashSet<(u32, u32)> =
                c.i.iter().cloned().zip(c.j.iter().cloned()).collect();
            for pair in brute_force(p, 0.7) {
                assert!(table.contains(&pair), "{what}: {pair:?} missing");
            }
        };
        // a first search makes the grid; then disc 10 far outside it, then disc
        // 20 beside it: only the list of moved discs can find that pair
        p.x[5] += 0.3;
        ns.refresh(&p, &mut c);
        (p.x[10], p.y[10]) = (2000.0, 2000.0);
        ns.refresh(&p, &mut c);
        (p.x[20], p.y[20]) = (2000.0 + p.radius[10] + p.radius[20] + 0.1, 2000.0);
        ns.refresh(&p, &mut c);
        assert_eq!(ns.rebuilds, 1, "both were searched alone");
        holds_every_pair(&p, &c, "beside the far disc");
        assert!(c.i.iter().zip(&c.j).any(|(&i, &j)| (i, j) == (10, 20)));
        // disc 30 just left of the leftmost disc, in the column of cells before
        // the grid's first
        let edge = (0..p.len())
            .filter(|&k| k != 10 && k != 20)
            .min_by(|&a, &b| p.x[a].total_cmp(&p.x[b]))
            .unwrap();
        (p.x[30], p.y[30]) = (p.x[edge] - p.radius[edge] - p.radius[30] - 0.1, p.y[edge]);
        ns.refresh(&p, &mut c);
        assert_eq!(ns.rebuilds, 1);
        holds_every_pair(&p, &c, "left of the grid");
        // then rounds of up to 30 discs moved up to 100 m (several cells)
        for round in 0..40 {
            let moved = rng.gen_range(1..=30);
            for _ in 0..moved {
                let k = rng.gen_range(0..p.len());
                p.x[k] += rng.gen_range(-100.0..100.0);
                p.y[k] += rng.gen_range(-100.0..100.0);
            }
            ns.refresh(&p, &mut c);
            holds_every_pair(&p, &c, &format!("round {round}"));
        }
        assert!(ns.partial_searches >= 10, "{}", ns.partial_searches);
    }

    #[test]
    fn blocks_own_the_pairs_of_their_i_and_list_every_cross_pair_once() {
        // a long row-ordered strip of 3 blocks and a bit
        let (cols, rows) = (64usize, (3 * MIN_BLOCK + 500) / 64 + 1);
        let discs: Vec<Disc> = (0..cols * rows)
            .map(|k| Disc {
                x: 2.0 * (k % cols) as f64 + if (k / cols) % 2 == 1 { 1.0 } else { 0.0 },
                y: 3f64.sqrt() * (k / cols) as f64,
                r: 1.0,
            })
            .collect();
        let n = discs.len();
        assert!(n >= PARALLEL_MIN);
        let p = Particles::from_discs(&discs, 1.0, 1.0);
        let mut c = Contacts::default();
        NeighborSearch::new(0.1, 0.0).rebuild(&p, &mut c);
        let len = block_len(n);
        assert_eq!(len, MIN_BLOCK);
        let blocks = n.div_ceil(len);
        assert_eq!(c.block_pairs.len(), blocks + 1);
        assert_eq!(*c.block_pairs.last().unwrap() as usize, c.len());
        let mut expected_cross = vec![];
        for b in 0..blocks {
            for k in c.block_pairs[b] as usize..c.block_pairs[b + 1] as usize {
                assert_eq!(c.i[k] as usize / len, b);
                if c.j[k] as usize / len != b {
                    expected_cross.push(k);
                }
            }
        }
        // a band of rows: only the rows at a boundary cross it
        assert!(!expected_cross.is_empty() && expected_cross.len() < c.len() / 10);
        for b in 0..blocks {
            let owned = (c.block_pairs[b] as usize..c.block_pairs[b + 1] as usize)
                .filter(|&k| c.j[k] as usize / len != b)
                .count();
            assert_eq!((c.block_cross[b + 1] - c.block_cross[b]) as usize, owned);
        }
        assert_eq!(c.cross_fx.len(), expected_cross.len());
        // slot s is the s-th cross pair; each j lists its slots in increasing order
        let mut seen = vec![false; expected_cross.len()];
        for q in 0..n {
            let slots = &c.cross_of[c.cross_start[q] as usize..c.cross_start[q + 1] as usize];
            assert!(slots.windows(2).all(|w| w[0] < w[1]));
            for &s in slots {
                assert_eq!(c.j[expected_cross[s as usize]] as usize, q);
                assert!(!seen[s as usize]);
                seen[s as usize] = true;
            }
        }
        assert!(seen.iter().all(|&x| x));
    }
}
