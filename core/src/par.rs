//! Data-parallel loops that run on rayon when the `parallel` feature is on (native) and
//! serially otherwise (wasm), with one code path for the callers.

/// Calls `f(i, &mut data[i])` for every element.
pub(crate) fn for_each_indexed<T: Send, F>(data: &mut [T], f: F)
where
    F: Fn(usize, &mut T) + Sync + Send,
{
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        data.par_iter_mut().enumerate().for_each(|(i, v)| f(i, v));
    }
    #[cfg(not(feature = "parallel"))]
    {
        data.iter_mut().enumerate().for_each(|(i, v)| f(i, v));
    }
}

/// Calls `f(y, row)` for every row of `width` elements.
pub(crate) fn for_each_row<T: Send, F>(data: &mut [T], width: usize, f: F)
where
    F: Fn(usize, &mut [T]) + Sync + Send,
{
    if width == 0 {
        return;
    }
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        data.par_chunks_mut(width)
            .enumerate()
            .for_each(|(y, r)| f(y, r));
    }
    #[cfg(not(feature = "parallel"))]
    {
        data.chunks_mut(width)
            .enumerate()
            .for_each(|(y, r)| f(y, r));
    }
}
