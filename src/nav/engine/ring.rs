//! Fixed-capacity FIFO of the filter's measurement queues.

/// Fixed-capacity FIFO (no allocation after construction).
#[derive(Debug, Clone)]
pub struct Ring<T: Copy + Default, const C: usize> {
    buf: Box<[T; C]>,
    head: usize,
    len: usize,
}

impl<T: Copy + Default, const C: usize> Default for Ring<T, C> {
    fn default() -> Self {
        Self {
            buf: Box::new([T::default(); C]),
            head: 0,
            len: 0,
        }
    }
}

impl<T: Copy + Default, const C: usize> Ring<T, C> {
    pub fn push(&mut self, v: T) -> bool {
        if self.len == C {
            return false;
        }
        self.buf[(self.head + self.len) % C] = v;
        self.len += 1;
        true
    }
    pub fn front(&self) -> Option<&T> {
        (self.len > 0).then(|| &self.buf[self.head])
    }
    /// The i-th element from the front.
    pub fn get(&self, i: usize) -> Option<&T> {
        (i < self.len).then(|| &self.buf[(self.head + i) % C])
    }
    pub fn pop(&mut self) -> Option<T> {
        if self.len == 0 {
            return None;
        }
        let v = self.buf[self.head];
        self.head = (self.head + 1) % C;
        self.len -= 1;
        Some(v)
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn is_full(&self) -> bool {
        self.len == C
    }
}

/// Capacity of the measurement queues of the filter.
pub const MEAS_QUEUE: usize = 512;
