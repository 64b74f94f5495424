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

/// Items in a table, with the free slots as a bitset: a new item takes the lowest free
/// slot, so the nodes one step's commit adds (its children, in tree order) lie in
/// increasing memory order and the next step's cursors, which walk them in that order,
/// read the table forwards; and a table whose top is free can be cut back.
#[derive(Debug, Clone)]
pub struct Arena<T> {
    items: Vec<Option<T>>,
    /// Bit `i % 64` of word `i / 64`: slot `i` is free.
    free: Vec<u64>,
    /// No free slot lies in a word below this one.
    first_free: usize,
    live: usize,
}

impl<T> Default for Arena<T> {
    fn default() -> Self {
        Arena {
            items: Vec::new(),
            free: Vec::new(),
            first_free: 0,
            live: 0,
        }
    }
}

impl<T> Arena<T> {
    pub fn alloc(&mut self, item: T) -> Id<T> {
        let i = if self.live < self.items.len() {
            let w = (self.first_free..self.free.len())
                .find(|&w| self.free[w] != 0)
                .expect("a table with fewer live items than slots has a free slot");
            self.first_free = w;
            let i = w * 64 + self.free[w].trailing_zeros() as usize;
            self.free[w] &= self.free[w] - 1;
            self.items[i] = Some(item);
            i
        } else {
            let i = self.items.len();
            self.items.push(Some(item));
            if self.free.len() * 64 <= i {
                self.free.push(0);
            }
            i
        };
        self.live += 1;
        Id::new(u32::try_from(i).expect("more than 2^32 hypotheses"))
    }

    pub fn free(&mut self, id: Id<T>) -> T {
        let i = id.index();
        let item = self.items[i].take().expect("freeing a released hypothesis");
        self.free[i / 64] |= 1 << (i % 64);
        self.first_free = self.first_free.min(i / 64);
        self.live -= 1;
        item
    }

    /// The item `id` names, if it is alive.
    pub fn get(&self, id: Id<T>) -> Option<&T> {
        self.items.get(id.index()).and_then(Option::as_ref)
    }

    /// Slots in the table, live or free: every id is below it.
    pub fn table_len(&self) -> usize {
        self.items.len()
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

    /// Cut the free slots off the top of the table and give back the tables' spare room
    /// (see [`shrink_slack`]).
    pub fn shrink(&mut self) {
        while let Some(None) = self.items.last() {
            let i = self.items.len() - 1;
            self.free[i / 64] &= !(1 << (i % 64));
            self.items.pop();
        }
        self.free.truncate(self.items.len().div_ceil(64));
        self.first_free = self.first_free.min(self.free.len());
        shrink_slack(&mut self.items);
        shrink_slack(&mut self.free);
    }

    /// Bytes of the item table itself (not of what items own on the heap).
    pub fn table_bytes(&self) -> usize {
        self.items.capacity() * std::mem::size_of::<Option<T>>() + self.free.capacity() * 8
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

    #[test]
    fn takes_the_lowest_free_slot_and_cuts_a_free_top() {
        let mut a = Arena::default();
        let ids: Vec<_> = (0..200).map(|i| a.alloc(i)).collect();
        for i in [150, 3, 70, 199, 198] {
            a.free(ids[i]);
        }
        let taken: Vec<usize> = (0..3).map(|k| a.alloc(1000 + k).index()).collect();
        assert_eq!(taken, [3, 70, 150]);
        // 198 and 199 are free at the top: cut, and the next item goes on top again.
        a.shrink();
        assert_eq!(a.items.len(), 198);
        assert_eq!(a.alloc(7).index(), 198);
        assert_eq!(
            (a.len(), a.ids().count(), a[ids[0]], a[Id::new(3)]),
            (199, 199, 0, 1000)
        );
    }
}
