//! A fixed-length delay line: each push returns the value pushed N pushes earlier. The
//! predictors keep their windows in it and the simulation world's link is one.

/// Fixed-capacity ring of the last N values, oldest first out.
#[derive(Debug, Clone)]
pub struct Ring<T: Copy> {
    buf: Vec<T>,
    head: usize,
}

impl<T: Copy> Ring<T> {
    /// A ring of length `n` holding `v` everywhere.
    pub fn filled(n: usize, v: T) -> Self {
        Self {
            buf: vec![v; n],
            head: 0,
        }
    }

    /// A ring of length `n` whose `m`-th oldest value is `f(m)`.
    pub fn from_fn(n: usize, f: impl FnMut(usize) -> T) -> Self {
        Self {
            buf: (0..n).map(f).collect(),
            head: 0,
        }
    }

    /// Pushes `v` and returns the value that was pushed N pushes ago. With N = 0 the ring is
    /// empty and the value itself comes straight back.
    pub fn shift(&mut self, v: T) -> T {
        if self.buf.is_empty() {
            return v;
        }
        let old = std::mem::replace(&mut self.buf[self.head], v);
        self.head = (self.head + 1) % self.buf.len();
        old
    }

    /// The `m`-th stored value counting from the oldest (m < N).
    pub fn oldest_first(&self, m: usize) -> T {
        self.buf[(self.head + m) % self.buf.len()]
    }
}
