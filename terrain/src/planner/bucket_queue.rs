//! `BucketQueue`: a monotone priority queue of cell ids in buckets of equal width (Dial's).

/// A min-queue of cell ids keyed by priority, for searches whose popped priorities never
/// decrease (Dijkstra, and A* with a consistent heuristic).
///
/// A cell of priority `p` goes into bucket `floor(p / width)`. Only a window of `buckets.len()`
/// consecutive buckets can be occupied at once, because a search pushes priorities at most
/// `max_step` above the one it popped; so the buckets form a ring, and push and pop are O(1).
///
/// With `width` at most the cheapest edge, Dijkstra pops cells in exact order of cost up to ties
/// within a bucket, and no cell can improve another of its own bucket (Dial, "Shortest-path forest
/// with topological ordering", 1969). A bucket's key, `floor(p / width)`, never exceeds the
/// priority of a cell in it, which is what the search's stopping rule needs.
#[derive(Clone, Debug, Default)]
pub(super) struct BucketQueue {
    ring: Vec<Vec<u32>>,
    inverse_width: f64,
    width: f64,
    /// Bucket `k` holds priorities `origin + k * width ..`.
    origin: f64,
    /// The key of the bucket being emptied: no queued cell has a smaller key.
    current: u64,
    len: usize,
}

impl BucketQueue {
    /// Empties the queue for a search whose priorities start at `first` and rise by at most
    /// `max_step` per push, in buckets of `width` (both > 0).
    pub(super) fn reset(&mut self, width: f64, max_step: f64, first: f64) {
        // A power of two, so that a key's place in the ring is a mask rather than a division.
        let buckets = ((max_step / width).ceil() as usize)
            .saturating_add(3)
            .min(1 << 20)
            .next_power_of_two();
        self.ring.iter_mut().for_each(Vec::clear);
        self.ring
            .resize_with(buckets.max(self.ring.len()), Vec::new);
        self.ring.truncate(buckets);
        self.width = width;
        self.inverse_width = 1.0 / width;
        // The buckets start half a bucket below the first priority. Started at 0, an A* search
        // whose start is far from the goal would have its first cells queued early, out of
        // order, until the window caught up. And cells whose priority equals the first one but
        // for rounding (a remembered cost to the goal gives many) then share its bucket, rather than
        // falling on both sides of a boundary, which would have the search empty the lower
        // bucket before it could reach the goal in the upper one.
        self.origin = first - 0.5 * width;
        self.current = 0;
        self.len = 0;
    }

    /// Queues `id` at `priority`. A priority beyond the window (which only `f64` rounding or a
    /// wrong `max_step` could produce) is queued at the window's last bucket: earlier than due,
    /// which costs the search at most a reopening, never a wrong result. One below the current
    /// bucket (rounding again, by an ulp) is queued in the current bucket.
    #[inline]
    pub(super) fn push(&mut self, priority: f64, id: u32) {
        let window = self.ring.len() as u64;
        // A priority below the origin (or NaN) gets the current key. Through i64, whose
        // conversion from f64 takes fewer instructions than u64's: keys stay far below 2^63.
        let current = self.current as i64;
        let key = (((priority - self.origin) * self.inverse_width) as i64)
            .clamp(current, current + window as i64 - 1) as u64;
        self.ring[(key & (window - 1)) as usize].push(id);
        self.len += 1;
    }

    /// Pops a cell of the lowest bucket, with that bucket's lower bound on its priority.
    #[inline]
    pub(super) fn pop(&mut self) -> Option<(f64, u32)> {
        if self.len == 0 {
            return None;
        }
        let window = self.ring.len() as u64;
        loop {
            if let Some(id) = self.ring[(self.current & (window - 1)) as usize].pop() {
                self.len -= 1;
                return Some((self.origin + self.current as f64 * self.width, id));
            }
            self.current += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pops_by_bucket_with_a_lower_bound_on_each_priority() {
        let mut queue = BucketQueue::default();
        queue.reset(0.5, 3.0, 0.0);
        let mut state = 12345u32;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            f64::from(state % 1000) / 1000.0 * 3.0
        };
        let mut priorities = Vec::new();
        let mut last_popped = 0.0;
        let mut bounds = Vec::new();
        for round in 0..3000u32 {
            for _ in 0..(round % 3) {
                let priority = last_popped + next();
                queue.push(priority, priorities.len() as u32);
                priorities.push(priority);
            }
            if let Some((bound, id)) = queue.pop() {
                let priority = priorities[id as usize];
                assert!(bound <= priority && priority < bound + 0.5);
                last_popped = priority;
                bounds.push(bound);
            }
        }
        assert!(bounds.len() > 1000);
        assert!(bounds.windows(2).all(|pair| pair[0] <= pair[1]));
    }
}
