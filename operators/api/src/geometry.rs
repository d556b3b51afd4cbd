//! Frame conversions in one place: world <-> grid cell <-> egocentric local map, and camera
//! projection / back-projection. Owned by the perception work (issue 4); every operator uses
//! these rather than re-deriving them.
