//! A typed-index arena: hypotheses are addressed by small `Copy` ids, and freed slots are
//! reused, so memory follows the live tree rather than everything ever created.

use std::marker::PhantomData;
use std::num::NonZeroU32;

/// Index of an item in an [`Arena`], stored plus one so that `Option<Id>` is four bytes.
#[derive(Debug)]
pub struct Id<T>(NonZeroU32, PhantomData<fn() -> T>);

impl<T> Id<T> {
    pub(crate) fn new(index: u32) -> Self {
        let plus_one = index.checked_add(1).expect("more than 2^32 - 1 hypotheses");
        Id(
            NonZeroU32::new(plus_one).expect("index + 1 is never zero"),
            PhantomData,
        )
    }

    pub(crate) fn index(self) -> usize {
        self.0.get() as usize - 1
    }
}

impl<T> Clone for Id<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Id<T> {}
impl<T> PartialEq for Id<T> {
    fn eq(&self, other: &Self) -> bool {
        self.0 == other.0
    }
}
impl<T> Eq for Id<T> {}

/// Bytes a vector holds on the heap (its capacity), for memory accounting.
pub(crate) fn heap_bytes<T>(v: &Vec<T>) -> usize {
    v.capacity() * std::mem::size_of::<T>()
}

/// Give back a vector's spare room when it is more than an eighth of its length and
/// worth a page or so: what a large step left is not held through the small ones after it.
pub(crate) fn shrink_slack<T>(v: &mut Vec<T>) {
    let slack = v.capacity() - v.len();
    if slack > v.len() / 8 && slack * std::mem::size_of::<T>() > 1 << 16 {
        v.shrink_to_fit();
    }
}

/// Give the allocator's free pages back to the system, after a step that freed much.
/// glibc keeps what a worker thread frees in that thread's arena, resident though unused
/// (at 1.36e6 leaves on 2 threads, 0.70 of the resident size was what `memory()` counts;
/// benches/memory.py); `malloc_trim` returns the free pages of every arena. Elsewhere the
/// allocator is left alone.
pub(crate) fn trim_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        extern "C" {
            fn malloc_trim(pad: usize) -> std::ffi::c_int;
        }
        // SAFETY: glibc's `malloc_trim` takes no pointers and locks each arena it trims,
        // so any thread may call it at any time; its result (whether memory was returned)
        // is not needed.
        unsafe {
            malloc_trim(0);
        }
    }
}

#[derive(Debug, Clone)]
pub struct Arena<T> {
    items: Vec<Option<T>>,
    free: Vec<u32>,
    live: usize,
}

impl<T> Default for Arena<T> {
    fn default() -> Self {
        Arena {
            items: Vec::new(),
            free: Vec::new(),
            live: 0,
        }
    }
}

impl<T> Arena<T> {
    pub fn alloc(&mut self, item: T) -> Id<T> {
        self.live += 1;
        match self.free.pop() {
            Some(i) => {
                self.items[i as usize] = Some(item);
                Id::new(i)
            }
            None => {
                let i = u32::try_from(self.items.len()).expect("more than 2^32 hypotheses");
                self.items.push(Some(item));
                Id::new(i)
            }
        }
    }

    pub fn free(&mut self, id: Id<T>) -> T {
        let item = self.items[id.index()]
            .take()
            .expect("freeing a released hypothesis");
        self.free.push(id.index() as u32);
        self.live -= 1;
        item
    }

    /// Number of items alive.
    pub fn len(&self) -> usize {
        self.live
    }

    /// The ids alive, in index order.
    pub fn ids(&self) -> impl Iterator<Item = Id<T>> + '_ {
        self.items
            .iter()
            .enumerate()
            .filter(|(_, item)| item.is_some())
            .map(|(i, _)| Id::new(i as u32))
    }

    /// Give back the tables' spare room (see [`shrink_slack`]).
    pub fn shrink(&mut self) {
        shrink_slack(&mut self.items);
        shrink_slack(&mut self.free);
    }

    /// Bytes of the item table itself (not of what items own on the heap).
    pub fn table_bytes(&self) -> usize {
        self.items.capacity() * std::mem::size_of::<Option<T>>() + self.free.capacity() * 4
    }
}

impl<T> std::ops::Index<Id<T>> for Arena<T> {
    type Output = T;
    #[inline]
    fn index(&self, id: Id<T>) -> &T {
        self.items[id.index()]
            .as_ref()
            .expect("use of a released hypothesis")
    }
}

impl<T> std::ops::IndexMut<Id<T>> for Arena<T> {
    #[inline]
    fn index_mut(&mut self, id: Id<T>) -> &mut T {
        self.items[id.index()]
            .as_mut()
            .expect("use of a released hypothesis")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reuses_freed_slots() {
        let mut a = Arena::default();
        let x = a.alloc(1);
        let y = a.alloc(2);
        assert_eq!(a.free(x), 1);
        let z = a.alloc(3);
        assert_eq!(z, x);
        assert_eq!((a[y], a[z], a.len()), (2, 3, 2));
    }
}
