//! A small open-addressing hash table from packed 64-bit coordinate keys to `u32` values.
//!
//! Linear probing over a power-of-two table at most half full, Fibonacci hashing of the key.
//! Lookups are read-only and are issued from many threads at once while building kernel maps.

const EMPTY: u32 = u32::MAX;

#[derive(Debug, Clone)]
pub(crate) struct KeyTable {
    keys: Vec<u64>,
    vals: Vec<u32>,
    shift: u32,
    mask: usize,
}

impl KeyTable {
    /// A table for up to `n` keys.
    pub fn with_capacity(n: usize) -> Self {
        let cap = (2 * n).next_power_of_two().max(16);
        Self {
            keys: vec![0; cap],
            vals: vec![EMPTY; cap],
            shift: 64 - cap.trailing_zeros(),
            mask: cap - 1,
        }
    }

    #[inline]
    fn slot(&self, key: u64) -> usize {
        (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> self.shift) as usize
    }

    /// Inserts `key → val` (`val` must not be `u32::MAX`); returns the value already present, if any.
    pub fn insert(&mut self, key: u64, val: u32) -> Option<u32> {
        debug_assert!(val != EMPTY);
        let mut s = self.slot(key);
        loop {
            let v = self.vals[s];
            if v == EMPTY {
                self.keys[s] = key;
                self.vals[s] = val;
                return None;
            }
            if self.keys[s] == key {
                return Some(v);
            }
            s = (s + 1) & self.mask;
        }
    }

    /// The value stored for `key`.
    #[inline]
    pub fn get(&self, key: u64) -> Option<u32> {
        let mut s = self.slot(key);
        loop {
            let v = self.vals[s];
            if v == EMPTY {
                return None;
            }
            if self.keys[s] == key {
                return Some(v);
            }
            s = (s + 1) & self.mask;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn insert_get_and_duplicates() {
        let mut t = KeyTable::with_capacity(100);
        for k in 0..100u64 {
            assert_eq!(t.insert(k * 7919 + (k << 40), k as u32), None);
        }
        assert_eq!(t.insert(3 * 7919 + (3 << 40), 5), Some(3));
        for k in 0..100u64 {
            assert_eq!(t.get(k * 7919 + (k << 40)), Some(k as u32));
        }
        assert_eq!(t.get(1), None);
    }
}
