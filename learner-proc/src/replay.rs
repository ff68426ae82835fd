//! Replay memories: prioritized replay on a sum tree (Schaul et al. 2016)
//! and uniform replay, both ring buffers of fixed capacity.
//!
//! Prioritized: item `i` is drawn with probability `p_i^alpha / sum_j
//! p_j^alpha` (stratified: one draw per equal slice of the total mass) and
//! carries the importance weight `(N P(i))^-beta / max_j (N P(j))^-beta`.
//! New items get the largest priority seen so far unless their sender
//! gives one.

use rand::{Rng, RngExt};

/// A complete binary tree over `capacity` leaves whose inner nodes hold the
/// sum of their children (and, in `mins`, the minimum), so sampling by
/// mass and the total are O(log n).
#[derive(Debug, Clone)]
pub struct SumTree {
    capacity: usize,
    sums: Vec<f64>,
    mins: Vec<f64>,
}

impl SumTree {
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1).next_power_of_two();
        Self {
            capacity,
            sums: vec![0.0; 2 * capacity],
            mins: vec![f64::INFINITY; 2 * capacity],
        }
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn total(&self) -> f64 {
        self.sums[1]
    }

    /// The smallest value among the leaves that were ever set.
    pub fn min(&self) -> f64 {
        self.mins[1]
    }

    pub fn get(&self, i: usize) -> f64 {
        self.sums[self.capacity + i]
    }

    pub fn set(&mut self, i: usize, value: f64) {
        assert!(i < self.capacity, "leaf {i} of {}", self.capacity);
        assert!(value.is_finite() && value >= 0.0, "priority {value}");
        let mut k = self.capacity + i;
        self.sums[k] = value;
        self.mins[k] = value;
        while k > 1 {
            k /= 2;
            self.sums[k] = self.sums[2 * k] + self.sums[2 * k + 1];
            self.mins[k] = self.mins[2 * k].min(self.mins[2 * k + 1]);
        }
    }

    /// The leaf where the running sum of values passes `mass` (clamped into
    /// `[0, total)`).
    pub fn find(&self, mass: f64) -> usize {
        let mut mass = mass.clamp(0.0, self.total());
        let mut k = 1;
        while k < self.capacity {
            let left = self.sums[2 * k];
            if mass < left || self.sums[2 * k + 1] == 0.0 {
                k *= 2;
            } else {
                mass -= left;
                k = 2 * k + 1;
            }
        }
        k - self.capacity
    }
}

/// A ring buffer of fixed capacity: the storage both memories share.
#[derive(Debug, Clone)]
struct Ring<T> {
    items: Vec<T>,
    capacity: usize,
    next: usize,
}

impl<T> Ring<T> {
    fn new(capacity: usize) -> Self {
        Self {
            items: Vec::with_capacity(capacity.min(1 << 20)),
            capacity: capacity.max(1),
            next: 0,
        }
    }

    /// Stores `item` over the oldest once full; returns its slot.
    fn push(&mut self, item: T) -> usize {
        let slot = self.next;
        if self.items.len() < self.capacity {
            self.items.push(item);
        } else {
            self.items[slot] = item;
        }
        self.next = (self.next + 1) % self.capacity;
        slot
    }
}

/// One sampled batch: where the items are, and their importance weights.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    pub indices: Vec<usize>,
    pub weights: Vec<f32>,
}

/// The largest priority an item gets, whatever its sender or its TD
/// error says (common::graph::WIRE_VALUE_BOUND): one huge priority would
/// otherwise become `max_priority`, given to every later item without
/// one, and crowd the sampling onto itself.
pub const MAX_PRIORITY: f64 = 1.0e6;

#[derive(Debug, Clone)]
pub struct PrioritizedReplay<T> {
    tree: SumTree,
    ring: Ring<T>,
    pub alpha: f64,
    max_priority: f64,
    /// Added to |TD error| so no item's priority reaches zero.
    pub epsilon: f64,
}

impl<T> PrioritizedReplay<T> {
    pub fn new(capacity: usize, alpha: f64) -> Self {
        Self {
            tree: SumTree::new(capacity),
            ring: Ring::new(capacity),
            alpha,
            max_priority: 1.0,
            epsilon: 1e-6,
        }
    }

    pub fn len(&self) -> usize {
        self.ring.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ring.items.is_empty()
    }

    pub fn get(&self, i: usize) -> &T {
        &self.ring.items[i]
    }

    /// Stores `item`, overwriting the oldest once full, and returns its
    /// slot. `priority` is the sender's (e.g. its |TD error|); `None` takes
    /// the largest so far.
    pub fn push(&mut self, item: T, priority: Option<f64>) -> usize {
        let p = match priority {
            Some(p) if p.is_finite() && p >= 0.0 => (p + self.epsilon).min(MAX_PRIORITY),
            _ => self.max_priority,
        };
        self.max_priority = self.max_priority.max(p);
        let slot = self.ring.push(item);
        self.tree.set(slot, p.powf(self.alpha));
        slot
    }

    /// `n` items drawn by priority, one from each equal slice of the mass,
    /// with importance weights for `beta`. Empty when the memory is.
    pub fn sample(&self, n: usize, beta: f64, rng: &mut impl Rng) -> Batch {
        let mut batch = Batch {
            indices: Vec::with_capacity(n),
            weights: Vec::with_capacity(n),
        };
        if self.is_empty() || n == 0 {
            return batch;
        }
        let total = self.tree.total();
        let len = self.len() as f64;
        let slice = total / n as f64;
        // The largest weight belongs to the smallest priority.
        let max_w = (len * self.tree.min() / total).powf(-beta);
        for k in 0..n {
            let mass = slice * (k as f64 + rng.random::<f64>());
            let i = self.tree.find(mass).min(self.len() - 1);
            let p = self.tree.get(i) / total;
            batch.indices.push(i);
            batch.weights.push(((len * p).powf(-beta) / max_w) as f32);
        }
        batch
    }

    /// New priorities (|TD error|) for sampled items.
    pub fn update(&mut self, indices: &[usize], td_errors: &[f32]) {
        for (&i, &e) in indices.iter().zip(td_errors) {
            if i >= self.len() || !e.is_finite() {
                continue;
            }
            let p = (e.abs() as f64 + self.epsilon).min(MAX_PRIORITY);
            self.max_priority = self.max_priority.max(p);
            self.tree.set(i, p.powf(self.alpha));
        }
    }
}

/// Uniform replay: every stored item equally likely, all weights 1.
#[derive(Debug, Clone)]
pub struct UniformReplay<T> {
    ring: Ring<T>,
}

impl<T> UniformReplay<T> {
    pub fn new(capacity: usize) -> Self {
        Self {
            ring: Ring::new(capacity),
        }
    }

    pub fn len(&self) -> usize {
        self.ring.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ring.items.is_empty()
    }

    pub fn get(&self, i: usize) -> &T {
        &self.ring.items[i]
    }

    pub fn push(&mut self, item: T) {
        self.ring.push(item);
    }

    pub fn sample(&self, n: usize, rng: &mut impl Rng) -> Batch {
        if self.is_empty() {
            return Batch {
                indices: vec![],
                weights: vec![],
            };
        }
        Batch {
            indices: (0..n).map(|_| rng.random_range(0..self.len())).collect(),
            weights: vec![1.0; n],
        }
    }
}

/// Prioritized replay of transitions in flat storage: one contiguous array
/// per field (states, actions, rewards, discounts, next states), indexed by
/// the slot the priorities give, so storing a transition copies its floats
/// and allocates nothing once the arrays have grown (they grow with the
/// memory up to its capacity, never past it).
#[derive(Debug, Clone)]
pub struct TransitionReplay {
    /// The priorities and the ring's slots (the items themselves are
    /// empty: the floats live in the arrays below).
    index: PrioritizedReplay<()>,
    obs_dim: usize,
    state: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    discount: Vec<f32>,
    next: Vec<f32>,
}

/// One stored transition, in place.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransitionRef<'a> {
    pub state: &'a [f32],
    pub action: [f32; 2],
    pub reward: f32,
    pub discount: f32,
    pub next: &'a [f32],
}

impl<'a> TransitionRef<'a> {
    /// As it travels from an actor (without a priority), for the checks
    /// of the wire's layout (`common::graph::TransitionBounds`).
    pub fn wire(&self) -> common::graph::WireTransition<'a> {
        common::graph::WireTransition {
            state: self.state,
            action: self.action,
            reward: self.reward,
            discount: self.discount,
            priority: None,
            next: self.next,
        }
    }
}

/// One batch as an update takes it: `len` rows of each, states and next
/// states of `obs_dim` floats a row; TD3's actions are two floats a row
/// (window coordinates), the DQN's one action-grid index a row (`A`);
/// `discount` is each row's bootstrap factor (gamma^n for an n-step
/// return, 0 at a terminal state) and `weights` its importance weight.
#[derive(Debug, Clone, Copy)]
pub struct Rows<'a, A> {
    pub state: &'a [f32],
    pub action: &'a [A],
    pub reward: &'a [f32],
    pub next: &'a [f32],
    pub discount: &'a [f32],
    pub weights: &'a [f32],
    pub len: usize,
}

/// A sampled batch gathered into contiguous rows, as the learners take it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Gathered {
    pub state: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub discount: Vec<f32>,
    pub next: Vec<f32>,
}

impl<'a, A> Rows<'a, A> {
    /// The same rows with other actions (the DQN's grid indices for
    /// TD3's window coordinates).
    pub fn with_actions<B>(self, action: &'a [B]) -> Rows<'a, B> {
        Rows {
            state: self.state,
            action,
            reward: self.reward,
            next: self.next,
            discount: self.discount,
            weights: self.weights,
            len: self.len,
        }
    }
}

impl Gathered {
    /// The gathered batch as an update takes it, with each row's
    /// importance weight.
    pub fn rows<'a>(&'a self, weights: &'a [f32]) -> Rows<'a, f32> {
        Rows {
            state: &self.state,
            action: &self.action,
            reward: &self.reward,
            next: &self.next,
            discount: &self.discount,
            weights,
            len: self.reward.len(),
        }
    }
}

/// A batch held whole, its rows and their importance weights: what the
/// updates' tests build and hand them, as [`Owned::rows`].
#[cfg(test)]
#[derive(Debug, Clone, Default)]
pub(crate) struct Owned {
    pub state: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub next: Vec<f32>,
    pub discount: Vec<f32>,
    pub weights: Vec<f32>,
}

#[cfg(test)]
impl Owned {
    pub fn rows(&self) -> Rows<'_, f32> {
        Rows {
            state: &self.state,
            action: &self.action,
            reward: &self.reward,
            next: &self.next,
            discount: &self.discount,
            weights: &self.weights,
            len: self.reward.len(),
        }
    }
}

impl TransitionReplay {
    pub fn new(capacity: usize, alpha: f64, obs_dim: usize) -> Self {
        Self {
            index: PrioritizedReplay::new(capacity, alpha),
            obs_dim,
            state: Vec::new(),
            action: Vec::new(),
            reward: Vec::new(),
            discount: Vec::new(),
            next: Vec::new(),
        }
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Stores a transition (its states of [`Self::obs_dim`] numbers) over
    /// the oldest once full, with the sender's priority or, without one,
    /// the largest so far.
    pub fn push(&mut self, t: &common::graph::WireTransition, priority: Option<f64>) -> usize {
        let d = self.obs_dim;
        assert!(
            t.state.len() == d && t.next.len() == d,
            "transition of {} and {} numbers in a replay of {d}",
            t.state.len(),
            t.next.len()
        );
        let slot = self.index.push((), priority);
        if slot * d == self.state.len() {
            self.state.extend_from_slice(t.state);
            self.next.extend_from_slice(t.next);
            self.action.extend_from_slice(&t.action);
            self.reward.push(t.reward);
            self.discount.push(t.discount);
        } else {
            self.state[slot * d..(slot + 1) * d].copy_from_slice(t.state);
            self.next[slot * d..(slot + 1) * d].copy_from_slice(t.next);
            self.action[2 * slot..2 * slot + 2].copy_from_slice(&t.action);
            self.reward[slot] = t.reward;
            self.discount[slot] = t.discount;
        }
        slot
    }

    pub fn get(&self, i: usize) -> TransitionRef<'_> {
        let d = self.obs_dim;
        TransitionRef {
            state: &self.state[i * d..(i + 1) * d],
            action: [self.action[2 * i], self.action[2 * i + 1]],
            reward: self.reward[i],
            discount: self.discount[i],
            next: &self.next[i * d..(i + 1) * d],
        }
    }

    /// `n` transitions by priority (see [`PrioritizedReplay::sample`]).
    pub fn sample(&self, n: usize, beta: f64, rng: &mut impl Rng) -> Batch {
        self.index.sample(n, beta, rng)
    }

    /// The transitions at `indices`, row after row, into `out` (its
    /// vectors reused).
    pub fn gather(&self, indices: &[usize], out: &mut Gathered) {
        let d = self.obs_dim;
        for v in [
            &mut out.state,
            &mut out.action,
            &mut out.reward,
            &mut out.discount,
            &mut out.next,
        ] {
            v.clear();
        }
        for &i in indices {
            out.state.extend_from_slice(&self.state[i * d..(i + 1) * d]);
            out.next.extend_from_slice(&self.next[i * d..(i + 1) * d]);
            out.action.extend_from_slice(&self.action[2 * i..2 * i + 2]);
            out.reward.push(self.reward[i]);
            out.discount.push(self.discount[i]);
        }
    }

    /// New priorities (|TD error|) for sampled transitions.
    pub fn update(&mut self, indices: &[usize], td_errors: &[f32]) {
        self.index.update(indices, td_errors);
    }
}

/// What a checkpoint says of a replay memory besides its arrays (see
/// [`TransitionReplay::sections`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayHeader {
    /// Transitions stored.
    pub len: u64,
    /// The ring's next slot: where the next transition goes.
    pub next: u64,
    /// The priority a transition without one gets.
    pub max_priority: f64,
}

/// A saved replay memory that does not fit the one it is restored into,
/// or whose contents are out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("replay in the checkpoint: {0}")]
pub struct ReplayError(String);

impl ReplayError {
    pub fn new(message: impl Into<String>) -> Self {
        Self(message.into())
    }
}

/// The names of a saved replay's sections, in order.
pub const REPLAY_SECTIONS: [&str; 6] = [
    "replay.priorities",
    "replay.state",
    "replay.action",
    "replay.reward",
    "replay.discount",
    "replay.next",
];

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn f32s(name: &str, b: &[u8], want: usize) -> Result<Vec<f32>, ReplayError> {
    if b.len() != 4 * want {
        return Err(ReplayError(format!(
            "section `{name}` holds {} bytes, {want} numbers need {}",
            b.len(),
            4 * want
        )));
    }
    let v: Vec<f32> = b
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect();
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(ReplayError(format!(
            "section `{name}`: number {i} is {}",
            v[i]
        ))),
        None => Ok(v),
    }
}

impl TransitionReplay {
    /// What [`Self::restore`] needs besides the sections.
    pub fn header(&self) -> ReplayHeader {
        ReplayHeader {
            len: self.len() as u64,
            next: self.index.ring.next as u64,
            max_priority: self.index.max_priority,
        }
    }

    /// The stored transitions and their priorities (as the sum tree holds
    /// them, raised to alpha) as little-endian bytes, named as
    /// [`REPLAY_SECTIONS`].
    pub fn sections(&self) -> Vec<(&'static str, Vec<u8>)> {
        let priorities: Vec<u8> = (0..self.len())
            .flat_map(|i| self.index.tree.get(i).to_le_bytes())
            .collect();
        let arrays = [
            &self.state,
            &self.action,
            &self.reward,
            &self.discount,
            &self.next,
        ];
        std::iter::once(priorities)
            .chain(arrays.map(|a| f32_bytes(a)))
            .zip(REPLAY_SECTIONS)
            .map(|(b, n)| (n, b))
            .collect()
    }

    /// A memory of `capacity`, `alpha` and `obs_dim` holding what
    /// [`Self::header`] and [`Self::sections`] saved; an error, never a
    /// panic, where the sizes do not fit or a number is out of range.
    pub fn restore(
        capacity: usize,
        alpha: f64,
        obs_dim: usize,
        header: &ReplayHeader,
        sections: &[(String, Vec<u8>)],
    ) -> Result<Self, ReplayError> {
        let bad = |m: String| Err(ReplayError(m));
        let (len, next) = (header.len as usize, header.next as usize);
        if len > capacity.max(1) {
            return bad(format!("{len} transitions, the memory holds {capacity}"));
        }
        let full = len == capacity.max(1);
        if next >= capacity.max(1) || (!full && next != len) {
            return bad(format!("next slot {next} with {len} of {capacity} stored"));
        }
        // A memory's largest priority starts at 1 and only grows.
        let mp = header.max_priority;
        if !(mp.is_finite() && (1.0..=MAX_PRIORITY).contains(&mp)) {
            return bad(format!("max_priority {mp}"));
        }
        let section = |name: &str| -> Result<&[u8], ReplayError> {
            sections
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, b)| b.as_slice())
                .ok_or_else(|| ReplayError(format!("no section `{name}`")))
        };
        let p = section(REPLAY_SECTIONS[0])?;
        if p.len() != 8 * len {
            return bad(format!(
                "{} bytes of priorities for {len} transitions",
                p.len()
            ));
        }
        let most = MAX_PRIORITY.powf(alpha);
        let mut r = Self::new(capacity, alpha, obs_dim);
        for (i, c) in p.chunks_exact(8).enumerate() {
            let v = f64::from_le_bytes(c.try_into().expect("8 bytes"));
            // At least epsilon^alpha: a zero would make the smallest
            // priority, and so every importance weight, zero.
            if !(v.is_finite() && v > 0.0 && v <= most) {
                return bad(format!("priority {i} is {v}"));
            }
            r.index.tree.set(i, v);
        }
        let d = obs_dim;
        let [_, state, action, reward, discount, next_state] = REPLAY_SECTIONS;
        r.state = f32s(state, section(state)?, len * d)?;
        r.action = f32s(action, section(action)?, len * 2)?;
        r.reward = f32s(reward, section(reward)?, len)?;
        r.discount = f32s(discount, section(discount)?, len)?;
        r.next = f32s(next_state, section(next_state)?, len * d)?;
        if let Some(i) = r.discount.iter().position(|g| !(0.0..=1.0).contains(g)) {
            return bad(format!("discount {i} is {}", r.discount[i]));
        }
        r.index.ring.items = vec![(); len];
        r.index.ring.next = next;
        r.index.max_priority = mp;
        Ok(r)
    }
}

/// Beta annealed linearly from `start` to 1 over `steps`.
pub fn beta_at(start: f64, steps: u64, step: u64) -> f64 {
    if steps == 0 {
        return 1.0;
    }
    (start + (1.0 - start) * step as f64 / steps as f64).min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn sum_tree_totals_and_finds() {
        let mut t = SumTree::new(5);
        assert_eq!(t.capacity(), 8);
        for (i, v) in [1.0, 2.0, 3.0, 4.0, 0.0].iter().enumerate() {
            t.set(i, *v);
        }
        assert_eq!(t.total(), 10.0);
        assert_eq!(t.min(), 0.0);
        assert_eq!(t.find(0.5), 0);
        assert_eq!(t.find(1.0), 1);
        assert_eq!(t.find(2.99), 1);
        assert_eq!(t.find(3.0), 2);
        assert_eq!(t.find(9.99), 3);
        assert_eq!(
            t.find(100.0),
            3,
            "past the end lands on the last non-empty leaf"
        );
        t.set(1, 0.5);
        assert_eq!(t.total(), 8.5);
        assert_eq!(t.find(1.2), 1);
        assert_eq!(t.find(1.6), 2);
    }

    /// A sender's huge (finite) priority, or a huge TD error, is capped:
    /// it does not become the priority of every item that comes without
    /// one.
    #[test]
    fn a_huge_priority_is_capped() {
        let mut r = PrioritizedReplay::new(8, 0.6);
        r.push(0u32, Some(1.0));
        r.push(1, Some(3.4e38));
        assert_eq!(r.max_priority, MAX_PRIORITY);
        let fresh = r.push(2, None);
        r.update(&[0], &[3.0e38]);
        assert_eq!(r.max_priority, MAX_PRIORITY);
        let cap = MAX_PRIORITY.powf(0.6);
        assert!((r.tree.get(fresh) - cap).abs() <= 1e-9 * cap);
        assert!((r.tree.get(0) - cap).abs() <= 1e-9 * cap);
    }

    #[test]
    fn samples_in_proportion_to_priority() {
        // Priorities 1, 2, 3, 4 with alpha 1: probabilities 0.1 .. 0.4.
        let mut r = PrioritizedReplay::new(4, 1.0);
        r.epsilon = 0.0;
        for p in [1.0, 2.0, 3.0, 4.0] {
            r.push(p as u32, Some(p));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut counts = [0usize; 4];
        let draws = 40_000;
        for _ in 0..draws / 8 {
            for &i in &r.sample(8, 0.4, &mut rng).indices {
                counts[i] += 1;
            }
        }
        // Chi-square with 3 degrees of freedom: 16.3 is the 0.1% tail.
        let chi2: f64 = counts
            .iter()
            .enumerate()
            .map(|(i, &c)| {
                let e = draws as f64 * (i + 1) as f64 / 10.0;
                (c as f64 - e).powi(2) / e
            })
            .sum();
        assert!(chi2 < 16.3, "{counts:?} chi2 {chi2}");
    }

    #[test]
    fn alpha_flattens_and_weights_correct_the_bias() {
        let mut r = PrioritizedReplay::new(2, 0.5);
        r.epsilon = 0.0;
        r.push('a', Some(1.0));
        r.push('b', Some(4.0));
        // alpha 0.5: masses 1 and 2.
        assert_eq!(r.tree.total(), 3.0);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let b = r.sample(2, 1.0, &mut rng);
        // beta 1: w_i = 1 / (N P(i)), normalised by the largest.
        for (&i, &w) in b.indices.iter().zip(&b.weights) {
            let want = if i == 0 { 1.0 } else { 0.5 };
            assert!((w - want).abs() < 1e-6, "{i} {w}");
        }
    }

    #[test]
    fn new_items_get_the_largest_priority_and_updates_take() {
        let mut r = PrioritizedReplay::new(3, 1.0);
        r.push(0, Some(5.0));
        r.push(1, None);
        assert!((r.tree.get(1) - r.tree.get(0)).abs() < 1e-9);
        r.update(&[0, 1], &[0.5, -2.0]);
        assert!((r.tree.get(0) - 0.5).abs() < 1e-5);
        assert!((r.tree.get(1) - 2.0).abs() < 1e-5);
        // Non-finite errors and stale indices are ignored.
        r.update(&[0, 7], &[f32::NAN, 1.0]);
        assert!((r.tree.get(0) - 0.5).abs() < 1e-5);
    }

    #[test]
    fn ring_buffers_overwrite_the_oldest() {
        let mut r = PrioritizedReplay::new(2, 0.6);
        for k in 0..5 {
            r.push(k, None);
        }
        assert_eq!(r.len(), 2);
        assert_eq!((*r.get(0), *r.get(1)), (4, 3));
        let mut u = UniformReplay::new(3);
        for k in 0..4 {
            u.push(k);
        }
        assert_eq!((u.len(), *u.get(0)), (3, 3));
        let b = u.sample(10, &mut ChaCha8Rng::seed_from_u64(0));
        assert!(b.indices.iter().all(|&i| i < 3) && b.weights.iter().all(|&w| w == 1.0));
    }

    #[test]
    fn flat_transition_storage_keeps_each_transition_in_its_slot() {
        let wire = |k: usize| {
            let f = k as f32;
            (
                vec![f, f + 0.5, f + 0.25],
                [0.1 * f, -0.1 * f],
                vec![-f, -f, -f],
            )
        };
        let mut r = TransitionReplay::new(3, 0.6, 3);
        for k in 0..5 {
            let (s, a, n) = wire(k);
            let t = common::graph::WireTransition {
                state: &s,
                action: a,
                reward: k as f32,
                discount: 0.9,
                priority: Some(k as f32),
                next: &n,
            };
            assert_eq!(r.push(&t, Some(k as f64)), k % 3);
        }
        // 3 and 4 overwrote 0 and 1; 2 stayed.
        assert_eq!(r.len(), 3);
        for (slot, k) in [(0, 3), (1, 4), (2, 2)] {
            let (s, a, n) = wire(k);
            let t = r.get(slot);
            assert_eq!((t.state, t.action, t.next), (&s[..], a, &n[..]));
            assert_eq!((t.reward, t.discount), (k as f32, 0.9));
        }
        let mut g = Gathered::default();
        r.gather(&[2, 0, 2], &mut g);
        assert_eq!(g.state, [2.0, 2.5, 2.25, 3.0, 3.5, 3.25, 2.0, 2.5, 2.25]);
        assert_eq!(g.reward, [2.0, 3.0, 2.0]);
        assert_eq!(g.action.len(), 6);
        // The newest, with the largest priority, is drawn most often.
        let mut counts = [0; 3];
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..1000 {
            for &i in &r.sample(3, 0.4, &mut rng).indices {
                counts[i] += 1;
            }
        }
        assert!(counts[1] > counts[0] && counts[0] > counts[2], "{counts:?}");
    }

    #[test]
    fn beta_anneals_to_one() {
        assert_eq!(beta_at(0.4, 100, 0), 0.4);
        assert!((beta_at(0.4, 100, 50) - 0.7).abs() < 1e-12);
        assert_eq!(beta_at(0.4, 100, 500), 1.0);
    }

    #[test]
    fn a_saved_memory_comes_back_as_it_was_and_a_damaged_one_is_refused() {
        let d = 3;
        let mut m = TransitionReplay::new(5, 0.6, d);
        for k in 0..7u32 {
            let s = [k as f32, 1.0, 2.0];
            let t = common::graph::WireTransition {
                state: &s,
                action: [0.5, -0.5],
                reward: k as f32,
                discount: 0.99,
                priority: None,
                next: &s,
            };
            m.push(&t, Some(k as f64));
        }
        m.update(&[1, 3], &[7.0, 0.25]);
        let named = |m: &TransitionReplay| -> Vec<(String, Vec<u8>)> {
            m.sections()
                .into_iter()
                .map(|(n, b)| (n.to_string(), b))
                .collect()
        };
        let back = TransitionReplay::restore(5, 0.6, d, &m.header(), &named(&m)).unwrap();
        assert_eq!(back.header(), m.header());
        assert_eq!(back.len(), 5);
        for i in 0..5 {
            assert_eq!(back.get(i), m.get(i), "transition {i}");
            assert_eq!(back.index.tree.get(i), m.index.tree.get(i), "priority {i}");
        }
        assert_eq!(back.index.tree.total(), m.index.tree.total());
        // The same draws from the same stream.
        let mut a = ChaCha8Rng::seed_from_u64(3);
        let mut b = ChaCha8Rng::seed_from_u64(3);
        assert_eq!(back.sample(4, 0.4, &mut a), m.sample(4, 0.4, &mut b));
        // And the next transition goes where it would have.
        let mut m2 = back.clone();
        let s = [9.0, 9.0, 9.0];
        let t = common::graph::WireTransition {
            state: &s,
            action: [0.0, 0.0],
            reward: 0.0,
            discount: 1.0,
            priority: None,
            next: &s,
        };
        assert_eq!(m2.push(&t, None), m.clone().push(&t, None));

        // Damage, each named.
        let h = m.header();
        type Damage = Box<dyn Fn(&mut Vec<(String, Vec<u8>)>)>;
        let cases: Vec<(ReplayHeader, Damage, &str)> = vec![
            (
                ReplayHeader {
                    len: 6,
                    ..h.clone()
                },
                Box::new(|_| {}),
                "6 transitions",
            ),
            (
                ReplayHeader {
                    next: 9,
                    ..h.clone()
                },
                Box::new(|_| {}),
                "next slot 9",
            ),
            (
                ReplayHeader {
                    max_priority: f64::NAN,
                    ..h.clone()
                },
                Box::new(|_| {}),
                "max_priority",
            ),
            (
                ReplayHeader {
                    max_priority: 0.5,
                    ..h.clone()
                },
                Box::new(|_| {}),
                "max_priority 0.5",
            ),
            (
                h.clone(),
                Box::new(|s| s[0].1[8..16].copy_from_slice(&0f64.to_le_bytes())),
                "priority 1 is 0",
            ),
            (
                h.clone(),
                Box::new(|s| s[1].1[0..4].copy_from_slice(&f32::NAN.to_le_bytes())),
                "replay.state",
            ),
            (
                h.clone(),
                Box::new(|s| {
                    s[2].1.pop();
                }),
                "replay.action",
            ),
            (
                h.clone(),
                Box::new(|s| s[0].1[0..8].copy_from_slice(&1e300f64.to_le_bytes())),
                "priority 0",
            ),
            (
                h.clone(),
                Box::new(|s| s[4].1[0..4].copy_from_slice(&2.0f32.to_le_bytes())),
                "discount 0",
            ),
            (
                h.clone(),
                Box::new(|s| {
                    s.remove(5);
                }),
                "no section `replay.next`",
            ),
        ];
        for (header, damage, says) in cases {
            let mut sections = named(&m);
            damage(&mut sections);
            let e = TransitionReplay::restore(5, 0.6, d, &header, &sections)
                .unwrap_err()
                .to_string();
            assert!(e.contains(says), "{says}: {e}");
        }
        // Another memory's size.
        let e = TransitionReplay::restore(5, 0.6, 4, &h, &named(&m)).unwrap_err();
        assert!(e.to_string().contains("replay.state"), "{e}");
    }
}
