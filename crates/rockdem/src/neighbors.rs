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
use rayon::prelude::*;
use std::ops::Range;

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

    /// The first pair whose i is `d` or more (the table is sorted by i).
    fn first_pair_from(&self, d: usize) -> usize {
        self.i.partition_point(|&i| (i as usize) < d)
    }

    /// The pairs whose i lies in `discs`: a run, the table being sorted by i.
    fn pairs_of(&self, discs: &Range<usize>) -> Range<usize> {
        self.first_pair_from(discs.start)..self.first_pair_from(discs.end)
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
                    let run = c.pairs_of(&(a as usize..a as usize + 1));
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
        if n == 0 {
            let mut new = Contacts::default();
            build_blocks(n, &mut new);
            *c = new;
            return dropped;
        }
        let (grid, cell_of) = CellGrid::new(&p.x, &p.y, self.cutoff(p));
        // The discs are searched in segments of consecutive i, in parallel at
        // PARALLEL_MIN discs and more once there is an old table. A segment's
        // pairs are the run of the sorted table that a search disc after disc
        // would write there, so the table (and every bit that follows from it) is
        // the same for any number of segments. Each segment writes into its room
        // in the new arrays, its share of the old table and a sixteenth more
        // (zeroed pages that cost nothing until written), and the rooms are then
        // closed up in place. One segment has no room: it grows its own arrays,
        // made here on the calling thread as large as the old table and a
        // sixteenth more, which become the table (a first rebuild, whose size
        // no one knows, is one segment, so that no thread of the pool holds a
        // growing array of the whole table).
        let parallel = n >= PARALLEL_MIN && !c.is_empty();
        let len = if parallel {
            n.div_ceil(REBUILD_SEGMENTS).max(MIN_BLOCK)
        } else {
            n
        };
        let ranges: Vec<Range<usize>> = (0..n.div_ceil(len))
            .map(|k| k * len..((k + 1) * len).min(n))
            .collect();
        let olds: Vec<Range<usize>> = ranges.iter().map(|d| c.pairs_of(d)).collect();
        let room_for = |o: &Range<usize>| o.len() + o.len() / 16 + 16;
        let rooms: Vec<usize> = olds
            .iter()
            .map(|o| if parallel { room_for(o) } else { 0 })
            .collect();
        let total: usize = rooms.iter().sum();
        let mut new = Contacts {
            i: vec![0; total],
            j: vec![0; total],
            bonded: vec![false; total],
            xi: vec![0.0; total],
            ..Contacts::default()
        };
        let mut found: Vec<Found> = {
            let (mut i, mut j) = (&mut new.i[..], &mut new.j[..]);
            let (mut bonded, mut xi) = (&mut new.bonded[..], &mut new.xi[..]);
            let mut segments = Vec::with_capacity(ranges.len());
            for ((discs, old), &room) in ranges.into_iter().zip(&olds).zip(&rooms) {
                let (i0, i1) = std::mem::take(&mut i).split_at_mut(room);
                let (j0, j1) = std::mem::take(&mut j).split_at_mut(room);
                let (b0, b1) = std::mem::take(&mut bonded).split_at_mut(room);
                let (x0, x1) = std::mem::take(&mut xi).split_at_mut(room);
                (i, j, bonded, xi) = (i1, j1, b1, x1);
                let grown = if parallel { 0 } else { room_for(old) };
                segments.push(Segment {
                    discs,
                    old: old.start,
                    room: (i0, j0, b0, x0),
                    found: Found {
                        overflow: Pairs::with_capacity(grown),
                        ..Found::default()
                    },
                });
            }
            let reach = self.reach + self.skin;
            let search = |s: Segment| s.search(p, c, &grid, &cell_of, reach);
            if segments.len() > 1 && rayon::current_num_threads() > 1 {
                segments.into_par_iter().map(search).collect()
            } else {
                segments.into_iter().map(search).collect()
            }
        };
        drop((grid, cell_of));
        // the old table goes before the new one's force arrays are made
        *c = Contacts::default();
        let m: usize = found.iter().map(|f| f.pairs).sum();
        if !parallel {
            let Pairs(i, j, bonded, xi) = std::mem::take(&mut found[0].overflow);
            (new.i, new.j, new.bonded, new.xi) = (i, j, bonded, xi);
            // A first rebuild starts from an empty table, so its arrays grew by
            // doubling and hold up to twice the pairs (at a million discs, 38
            // bytes a disc of slack): give it back before the force arrays are
            // made.
            trim(&mut new.i);
            trim(&mut new.j);
            trim(&mut new.bonded);
            trim(&mut new.xi);
        } else if found.iter().all(|f| f.overflow.0.is_empty()) {
            // close up the rooms: each run moves down, never past its own start
            let (mut to, mut from) = (0, 0);
            for (f, room) in found.iter().zip(&rooms) {
                let run = from..from + f.pairs;
                new.i.copy_within(run.clone(), to);
                new.j.copy_within(run.clone(), to);
                new.bonded.copy_within(run.clone(), to);
                new.xi.copy_within(run, to);
                (to, from) = (to + f.pairs, from + room);
            }
            // the rooms' last sixteenth back to the system
            for v in [&mut new.i, &mut new.j] {
                v.truncate(m);
                v.shrink_to_fit();
            }
            new.bonded.truncate(m);
            new.bonded.shrink_to_fit();
            new.xi.truncate(m);
            new.xi.shrink_to_fit();
        } else {
            // a segment outgrew its room (a loose sample packing together): the
            // table is put together anew
            let (mut i, mut j) = (Vec::with_capacity(m), Vec::with_capacity(m));
            let (mut bonded, mut xi) = (Vec::with_capacity(m), Vec::with_capacity(m));
            let mut from = 0;
            for (f, room) in found.iter().zip(&rooms) {
                let run = from..from + f.pairs.min(*room);
                i.extend_from_slice(&new.i[run.clone()]);
                j.extend_from_slice(&new.j[run.clone()]);
                bonded.extend_from_slice(&new.bonded[run.clone()]);
                xi.extend_from_slice(&new.xi[run]);
                i.extend_from_slice(&f.overflow.0);
                j.extend_from_slice(&f.overflow.1);
                bonded.extend_from_slice(&f.overflow.2);
                xi.extend_from_slice(&f.overflow.3);
                from += room;
            }
            (new.i, new.j, new.bonded, new.xi) = (i, j, bonded, xi);
        }
        for f in found {
            dropped.extend(f.dropped);
        }
        new.fx.resize(m, 0.0);
        new.fy.resize(m, 0.0);
        build_blocks(n, &mut new);
        *c = new;
        dropped
    }
}

/// Segments of a parallel rebuild: about this many, of at least [`MIN_BLOCK`]
/// discs (the table does not depend on it).
const REBUILD_SEGMENTS: usize = 64;

/// One segment of a rebuild: the pairs whose i lies in `discs`, found from the
/// cell grid, given the state of the same pair in the old table and written into
/// the segment's room in the new arrays.
struct Segment<'a> {
    discs: Range<usize>,
    /// The first pair of the old table with i in `discs`.
    old: usize,
    /// i, j, bonded and xi of the new pairs.
    room: (&'a mut [u32], &'a mut [u32], &'a mut [bool], &'a mut [f64]),
    found: Found,
}

/// i, j, bonded and xi of pairs.
#[derive(Default)]
struct Pairs(Vec<u32>, Vec<u32>, Vec<bool>, Vec<f64>);

impl Pairs {
    fn with_capacity(n: usize) -> Self {
        Pairs(
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        )
    }
}

/// What a segment of a rebuild found.
#[derive(Default)]
struct Found {
    /// Its pairs: the first in its room, the rest in `overflow`.
    pairs: usize,
    overflow: Pairs,
    /// The bonded pairs of the old table that the new one no longer holds.
    dropped: Vec<(u32, u32)>,
}

impl Segment<'_> {
    fn push(&mut self, pair: (u32, u32, bool, f64)) {
        let (i, j, bonded, xi) = &mut self.room;
        let k = self.found.pairs;
        if k < i.len() {
            (i[k], j[k], bonded[k], xi[k]) = pair;
        } else {
            let o = &mut self.found.overflow;
            o.0.push(pair.0);
            o.1.push(pair.1);
            o.2.push(pair.2);
            o.3.push(pair.3);
        }
        self.found.pairs += 1;
    }

    /// Finds the segment's pairs `i < j` within `reach` of touching (`reach` is
    /// `d_crit + skin`), in `(i, j)` order, merging in the old table `c`.
    fn search(
        mut self,
        p: &Particles,
        c: &Contacts,
        grid: &CellGrid,
        cell_of: &[u32],
        reach: f64,
    ) -> Found {
        let mut scratch: Vec<u32> = Vec::new();
        let mut old = self.old;
        let key = |k: usize| ((c.i[k] as u64) << 32) | c.j[k] as u64;
        for i in self.discs.clone() {
            // every disc of the 3 x 3 cells is a candidate; the kept ones are
            // written without a branch (which would be mispredicted on about half
            // of them): each overwrites the slot until one is kept
            let mut runs: [&[u32]; 3] = [&[]; 3];
            for (slot, run) in runs.iter_mut().zip(grid.rows_around(cell_of[i])) {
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
                    let reach = p.radius[i] + p.radius[j] + reach;
                    scratch[kept] = jj;
                    kept += usize::from((j > i) & (ddx * ddx + ddy * ddy < reach * reach));
                }
            }
            scratch.truncate(kept);
            scratch.sort_unstable();
            for &jj in &scratch {
                // advance the old list to (i, jj), carrying the state of a matching pair
                let want = ((i as u64) << 32) | jj as u64;
                while old < c.len() && key(old) < want {
                    if c.bonded[old] {
                        self.found.dropped.push((c.i[old], c.j[old]));
                    }
                    old += 1;
                }
                let (bonded, xi) = if old < c.len() && key(old) == want {
                    old += 1;
                    (c.bonded[old - 1], c.xi[old - 1])
                } else {
                    (false, 0.0)
                };
                self.push((i as u32, jj, bonded, xi));
            }
        }
        // the old pairs of the segment past its last new one
        while old < c.len() && (c.i[old] as usize) < self.discs.end {
            if c.bonded[old] {
                self.found.dropped.push((c.i[old], c.j[old]));
            }
            old += 1;
        }
        self.found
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
    c.block_discs = n;
    let len = block_len(n);
    let blocks = n.div_ceil(len);
    // the table is sorted by i, so each block's pairs are one run (checked below)
    let block_pairs: Vec<u32> = (0..blocks)
        .map(|b| c.first_pair_from(b * len) as u32)
        .chain([c.len() as u32])
        .collect();
    // pair k is in order: i < j < n, and after the pair before it
    let ordered = |k: usize| {
        let (i, j) = (c.i[k], c.j[k]);
        i < j && (j as usize) < n && (k == 0 || (c.i[k - 1], c.j[k - 1]) < (i, j))
    };
    // Each block checks its pairs (together the blocks check every pair, the
    // table's cut being monotone) and lists the j of its cross pairs, in pair
    // order.
    let scan = |b: usize| -> Result<Vec<u32>, usize> {
        let end = (b + 1) * len;
        let mut cross = Vec::new();
        for k in block_pairs[b] as usize..block_pairs[b + 1] as usize {
            if !ordered(k) {
                return Err(k);
            }
            if c.j[k] as usize >= end {
                cross.push(c.j[k]);
            }
        }
        Ok(cross)
    };
    let scanned: Vec<Result<Vec<u32>, usize>> = if blocks > 1 && rayon::current_num_threads() > 1 {
        (0..blocks).into_par_iter().map(scan).collect()
    } else {
        (0..blocks).map(scan).collect()
    };
    let bad = if block_pairs[0] == 0 && block_pairs.windows(2).all(|w| w[0] <= w[1]) {
        scanned.iter().find_map(|r| r.as_ref().err().copied())
    } else {
        // a cut that is not monotone (or pairs without discs): the table is not
        // sorted by i
        (0..c.len()).find(|&k| !ordered(k))
    };
    if let Some(k) = bad {
        let (i, j) = (c.i[k], c.j[k]);
        panic!("pair {k} ({i}, {j}): the table must be sorted, with i < j < {n}");
    }
    let cross: Vec<Vec<u32>> = scanned.into_iter().map(|r| r.expect("checked")).collect();
    c.block_pairs = block_pairs;
    c.block_cross.clear();
    c.block_cross.push(0);
    let mut m = 0u32;
    for list in &cross {
        m += list.len() as u32;
        c.block_cross.push(m);
    }
    let m = m as usize;
    for v in [&mut c.cross_fx, &mut c.cross_fy, &mut c.cross_torque] {
        v.clear();
        v.resize(m, 0.0);
    }
    c.cross_of.clear();
    c.cross_start.clear();
    if m == 0 {
        return;
    }
    c.cross_start.resize(n + 1, 0);
    for &j in cross.iter().flatten() {
        c.cross_start[j as usize + 1] += 1;
    }
    for p in 0..n {
        c.cross_start[p + 1] += c.cross_start[p];
    }
    let mut fill = c.cross_start[..n].to_vec();
    c.cross_of.resize(m, 0);
    for (slot, &j) in cross.iter().flatten().enumerate() {
        c.cross_of[fill[j as usize] as usize] = slot as u32;
        fill[j as usize] += 1;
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

    /// A rebuild above PARALLEL_MIN searches segments of the discs in parallel:
    /// on one thread and on two it finds the brute-force pairs, carries each kept
    /// pair's state, lists the bonded pairs it dropped in pair order, and gives
    /// the same table, through both ways of putting the segments together (each
    /// in its room; one outgrowing it).
    #[test]
    fn a_parallel_rebuild_finds_the_brute_force_pairs_and_keeps_state() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let discs: Vec<Disc> = (0..PARALLEL_MIN + 900)
            .map(|_| Disc {
                x: rng.gen_range(0.0..1600.0),
                y: rng.gen_range(0.0..1200.0),
                r: rng.gen_range(2.0..5.0),
            })
            .collect();
        let mut p = Particles::from_discs(&discs, 1.0, 1.0);
        let n = p.len();
        let (skin, reach) = (0.5, 0.2);
        let pairs = |c: &Contacts| -> Vec<(u32, u32)> {
            c.i.iter().cloned().zip(c.j.iter().cloned()).collect()
        };
        let pool = |t| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
        };
        // rebuilds (ns, c) on one and on two threads: the same table and drops
        let rebuild_both = |ns: &mut NeighborSearch, c: &mut Contacts, p: &Particles| {
            let (mut ns1, mut c1) = (ns.clone(), c.clone());
            let dropped1 = pool(1).install(|| ns1.rebuild(p, &mut c1));
            let dropped = pool(2).install(|| ns.rebuild(p, c));
            assert_eq!(dropped, dropped1);
            assert_eq!((&c.i, &c.j, &c.bonded), (&c1.i, &c1.j, &c1.bonded));
            assert_eq!(
                c.xi.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                c1.xi.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            );
            assert_eq!(
                (&c.block_pairs, &c.block_cross),
                (&c1.block_pairs, &c1.block_cross)
            );
            assert_eq!(
                (&c.cross_start, &c.cross_of),
                (&c1.cross_start, &c1.cross_of)
            );
            dropped
        };
        let mut ns = NeighborSearch::new(skin, reach);
        let mut c = Contacts::default();
        assert!(rebuild_both(&mut ns, &mut c, &p).is_empty());
        assert_eq!(pairs(&c), brute_force(&p, reach + skin));
        let gap = |p: &Particles, i: usize, j: usize| {
            ((p.x[i] - p.x[j]).powi(2) + (p.y[i] - p.y[j]).powi(2)).sqrt()
                - p.radius[i]
                - p.radius[j]
        };
        // bond every pair within reach, with a state of its own; then move the
        // discs a little and every 50th one far: its bonds leave the table
        let mut state = std::collections::BTreeMap::new();
        for k in 0..c.len() {
            let (i, j) = (c.i[k] as usize, c.j[k] as usize);
            c.bonded[k] = gap(&p, i, j) <= reach;
            c.xi[k] = k as f64 + 0.5;
            state.insert((c.i[k], c.j[k]), (c.bonded[k], c.xi[k]));
        }
        for k in 0..n {
            p.x[k] += 0.02 * (k % 7) as f64;
            if k % 50 == 0 {
                p.y[k] += 3000.0;
            }
        }
        let dropped = rebuild_both(&mut ns, &mut c, &p);
        assert_eq!(pairs(&c), brute_force(&p, reach + skin));
        let expected: Vec<(u32, u32)> = state
            .iter()
            .filter(|&(pair, &(bonded, _))| {
                bonded && c.i.iter().zip(&c.j).all(|(&i, &j)| (i, j) != *pair)
            })
            .map(|(&pair, _)| pair)
            .collect();
        assert!(expected.len() > 100, "{} bonds dropped", expected.len());
        assert_eq!(dropped, expected);
        for k in 0..c.len() {
            let (bonded, xi) = state
                .get(&(c.i[k], c.j[k]))
                .copied()
                .unwrap_or((false, 0.0));
            assert_eq!((c.bonded[k], c.xi[k]), (bonded, xi), "pair {k}");
        }
        // packed a fifth closer: far more pairs than the segments' rooms hold
        let before = c.len();
        for k in 0..n {
            (p.x[k], p.y[k]) = (0.8 * p.x[k], 0.8 * p.y[k]);
        }
        rebuild_both(&mut ns, &mut c, &p);
        assert!(
            c.len() > before + before / 8,
            "{} pairs, {before} before",
            c.len()
        );
        assert_eq!(pairs(&c), brute_force(&p, reach + skin));
    }

    /// The blocks check the table they cut: a pair out of order, anywhere in a
    /// table of one block or of several, is refused.
    #[test]
    fn blocks_refuse_a_table_out_of_order() {
        for n in [100, 3 * PARALLEL_MIN] {
            for bad in [0, n / 2, n - 3] {
                let mut c = Contacts::default();
                for i in 0..n as u32 - 1 {
                    c.i.push(i);
                    c.j.push(i + 1);
                }
                c.i.swap(bad, bad + 1);
                c.j.swap(bad, bad + 1);
                let r = std::panic::catch_unwind(move || build_blocks(n, &mut c));
                let message = *r.expect_err("refused").downcast::<String>().unwrap();
                assert!(message.contains("must be sorted"), "{message}");
            }
            let mut c = Contacts::default();
            (c.i, c.j) = (vec![0, 1], vec![1, n as u32]);
            assert!(
                std::panic::catch_unwind(move || build_blocks(n, &mut c)).is_err(),
                "j = n"
            );
        }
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
