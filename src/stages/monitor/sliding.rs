//! The monitor's fixed-capacity sliding windows.

/// Fixed-capacity sliding window with a contiguous slice view (storage 2×
/// capacity; one `copy_within` every `capacity` pushes, never an allocation).
#[derive(Debug, Clone)]
pub struct Sliding<T: Copy> {
    data: Vec<T>,
    start: usize,
    len: usize,
    cap: usize,
}

impl<T: Copy + Default> Sliding<T> {
    pub fn new(cap: usize) -> Self {
        Self {
            data: vec![T::default(); 2 * cap.max(1)],
            start: 0,
            len: 0,
            cap: cap.max(1),
        }
    }
    #[inline]
    pub fn push(&mut self, v: T) {
        if self.start + self.len == self.data.len() {
            self.data.copy_within(self.start..self.start + self.len, 0);
            self.start = 0;
        }
        self.data[self.start + self.len] = v;
        if self.len == self.cap {
            self.start += 1;
        } else {
            self.len += 1;
        }
    }
    #[inline]
    pub fn as_slice(&self) -> &[T] {
        &self.data[self.start..self.start + self.len]
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn is_full(&self) -> bool {
        self.len == self.cap
    }
    pub fn clear(&mut self) {
        self.start = 0;
        self.len = 0;
    }
}
