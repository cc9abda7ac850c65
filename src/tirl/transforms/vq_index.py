"""Exact nearest-codeword search for a large codebook that changes a few rows per update.

Brute force costs K distances per query (75-570 ms per batch of 256 at K = 500,000). Here the
codewords are filed into the Voronoi cells of a fixed set of centroids g; a moved codeword is
re-filed into the cell of its exactly computed nearest centroid, so every cell stays a Voronoi
cell, and a query x is answered exactly by scanning a few cells (Elkan-style bounds):
1. compute |x-g|^2 for every centroid (one matmul for the batch), scan the cell of the nearest
   one, h: best distance r;
2. any codeword in the cell of g is at least (|x-g|^2 - |x-h|^2) / (2 |g-h|) from x (the distance
   from x to the bisector of g and h), and at least |x-g| - R_g, R_g the cell's radius (the largest
   distance from g of any codeword filed into it since the build), so a cell is scanned only if the
   larger of the two bounds is below r; the bisector bound is at least |g-h|/2 - |x-h|, so h's
   neighbours are visited nearest first and the visit stops at the first with |g-h| >= 2 (|x-h| + r).
Identical codewords (a k-means codebook initialised from fewer states than K holds many) are filed
once: the others wait in a chain behind that representative, not scanned, until they move.
The matmul's float32 rounding (~1e-7 (|x|^2 + |g|^2)) is covered by a slack of 1e-5 (|x|^2 + |g|^2
+ |h|^2) on the bound; codeword distances are computed directly. The kernels are compiled by numba
(no Python loop per query).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import torch

SLACK = 1e-5  # relative rounding allowance on squared norms in the bisector test
UNFILED, HIDDEN = -1, -2  # cell_of values: not in the index yet; a duplicate behind a filed codeword
GROWTH = 2  # rebuild when the filed codewords have doubled: a search's cost grows with the cells' size
FAST = {"reassoc", "contract"}  # lets the scan vectorize; not nnan/ninf: best distances start at inf


def brute_force_nearest(x: torch.Tensor, codebook: torch.Tensor, chunk_elems: int = 1 << 22) -> torch.Tensor:
    """Index of the nearest codeword for each row of x, scanning the codebook in chunks (no B x K matrix)."""
    norms = (codebook * codebook).sum(1)
    chunk = max(1, chunk_elems // max(x.shape[0], 1))
    best_d = torch.full((x.shape[0],), math.inf, dtype=x.dtype, device=x.device)
    best_i = torch.zeros(x.shape[0], dtype=torch.long, device=x.device)
    for start in range(0, codebook.shape[0], chunk):
        # ||x - c||^2 - ||x||^2 = ||c||^2 - 2 x.c ; the row constant ||x||^2 does not change argmin
        d = torch.addmm(norms[start:start + chunk], x, codebook[start:start + chunk].T, alpha=-2.0)
        d_min, i_min = d.min(1)
        better = d_min < best_d
        best_d = torch.where(better, d_min, best_d)
        best_i = torch.where(better, i_min + start, best_i)
    return best_i


def default_cells(codebook_size: int) -> int:
    """About 2 sqrt(K) cells (1,414 at K = 500,000, ~350 codewords each): balances the pass over the
    centroids against the scans of the cells."""
    return max(1, min(codebook_size, round(2 * math.sqrt(codebook_size))))


class CodebookIndex:
    """Exact nearest codewords of a (K, D) codebook, kept in step with row updates by `update`."""

    def __init__(self, codebook: torch.Tensor, cells: int | None = None, seed: int = 0):
        codebook = codebook.detach()
        size, self.dim = codebook.shape
        self.cell_of = np.full(size, UNFILED, dtype=np.int64)  # cell, UNFILED or HIDDEN (a duplicate)
        self.slot_of = np.zeros(size, dtype=np.int64)
        self.dup_prev = np.full(size, -1, dtype=np.int64)  # chains of identical codewords behind the one filed
        self.dup_next = np.full(size, -1, dtype=np.int64)
        representatives = self._chain_duplicates(codebook)
        self.filed_at_build = representatives.numel()
        gen = torch.Generator().manual_seed(seed)
        centroids = _distinct_sample(codebook[representatives].to(torch.float64),
                                     cells or default_cells(self.filed_at_build), gen)
        self.cells = centroids.shape[0]
        self.centroids = centroids.to(torch.float32)
        self.centroid_norms = (self.centroids ** 2).sum(1)
        self.centroids64 = centroids.numpy()  # exact cell filing
        self.spacing = torch.cdist(centroids, centroids).numpy()
        self.neighbours = np.argsort(self.spacing, axis=1).astype(np.int32)  # each centroid's, nearest first
        rows = codebook[representatives].to(torch.float32)
        hint = self._nearest_centroid_guess(rows)
        capacity = int(torch.bincount(hint, minlength=self.cells).max()) * 5 // 4 + 8
        self.counts = np.zeros(self.cells, dtype=np.int64)
        self.radius = np.zeros(self.cells)  # an upper bound on each cell's members' distance from its centroid
        self.cell_vecs = np.zeros((self.cells, self.dim, capacity), dtype=np.float32)  # members transposed
        self.cell_ids = np.zeros((self.cells, capacity), dtype=np.int64)
        self.update(representatives, rows, hint=hint)

    def _nearest_centroid_guess(self, rows: torch.Tensor, chunk: int = 8192) -> torch.Tensor:
        """Nearest centroid by matmul (float32: almost always right; `_file` verifies it exactly)."""
        return torch.cat([torch.addmm(self.centroid_norms, part, self.centroids.T, alpha=-2.0).argmin(1)
                          for part in rows.split(chunk)])

    def outgrown(self) -> bool:
        """True once distinct codewords (duplicates drift apart) are GROWTH times those the cells were sized for."""
        return self.counts.sum() >= GROWTH * self.filed_at_build and self.cells < default_cells(self.cell_of.shape[0])

    def _chain_duplicates(self, codebook: torch.Tensor) -> torch.Tensor:
        """Link identical rows into chains headed by their lowest id; returns the heads.

        Rows are grouped by a hash of their bits (sorting K x D rows would take seconds); only rows
        equal to their predecessor in hash order are chained, so a collision merely files both."""
        x = _as_numpy(codebook)
        order = np.argsort(_row_hashes(x.view(np.int32)), kind="stable")  # ties keep ids in order
        same = np.all(x[order[1:]] == x[order[:-1]], axis=1)
        prev, nxt = order[:-1][same], order[1:][same]
        self.dup_next[prev], self.dup_prev[nxt] = nxt, prev
        self.cell_of[nxt] = HIDDEN
        heads = np.ones(len(order), dtype=bool)
        heads[1:] = ~same
        return torch.from_numpy(order[heads])

    def update(self, ids: torch.Tensor, vectors: torch.Tensor, hint: torch.Tensor | None = None) -> None:
        """Codewords ids now hold vectors (each re-filed into its nearest centroid's cell; hint: a likely
        cell per row, where to start looking)."""
        ids = np.ascontiguousarray(ids.reshape(-1).numpy(), dtype=np.int64)
        rows = _as_numpy(vectors.reshape(-1, self.dim))
        hints = np.full(ids.shape[0], -1, dtype=np.int64) if hint is None else hint.numpy().astype(np.int64)
        done = 0
        while done < ids.shape[0]:
            done = _file(ids, rows, hints, done, self.centroids64, self.spacing, self.neighbours, self.cell_of,
                         self.slot_of, self.dup_prev, self.dup_next, self.counts, self.radius, self.cell_vecs,
                         self.cell_ids)
            if done < ids.shape[0]:  # a cell is full: grow every cell's capacity by half and carry on
                self.cell_vecs = _grow(self.cell_vecs, axis=2)
                self.cell_ids = _grow(self.cell_ids, axis=1)

    def search(self, x: torch.Tensor) -> torch.Tensor:
        """Exact index of the nearest codeword for each row of x (N x D)."""
        x = x.detach().reshape(-1, self.dim).to(torch.float32).contiguous()
        d2 = torch.addmm(self.centroid_norms, x, self.centroids.T, alpha=-2.0)
        d2 += (x * x).sum(1, keepdim=True)
        out = np.empty(x.shape[0], dtype=np.int64)
        _search(x.numpy(), d2.numpy(), self.centroid_norms.numpy(), self.spacing, self.neighbours, self.counts,
                self.radius, self.cell_vecs, self.cell_ids, out)
        return torch.from_numpy(out)


def _as_numpy(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().to(torch.float32).numpy())


def _distinct_sample(points: torch.Tensor, n: int, gen: torch.Generator) -> torch.Tensor:
    """Up to n distinct rows of points in random order (coinciding centroids would give empty bisectors)."""
    pick = points[torch.randperm(points.shape[0], generator=gen)[: 4 * n]]
    unique = torch.unique(pick, dim=0)
    return unique[torch.randperm(unique.shape[0], generator=gen)[:n]].contiguous()


def _grow(a: np.ndarray, axis: int) -> np.ndarray:
    shape = list(a.shape)
    shape[axis] = shape[axis] * 3 // 2 + 8
    bigger = np.zeros(shape, dtype=a.dtype)
    bigger[tuple(slice(0, n) for n in a.shape)] = a
    return bigger


@numba.njit(cache=True)
def _row_hashes(bits):
    """FNV-1a hash of each row's bits (equal rows, equal hashes)."""
    out = np.empty(bits.shape[0], dtype=np.uint64)
    for i in range(bits.shape[0]):
        h = np.uint64(14695981039346656037)
        for k in range(bits.shape[1]):
            h = (h ^ np.uint64(np.uint32(bits[i, k]))) * np.uint64(1099511628211)
        out[i] = h
    return out


@numba.njit(cache=True)
def _nearest_centroid(v, old, centroids, spacing, neighbours):
    """The exact nearest centroid of v and its squared distance (float64). From a start cell g (its old
    one, or a guess) only centroids within 2 |v-g| of g can be nearer (triangle inequality), so only those
    are compared, nearest first."""
    if old < 0:
        best, best_d = 0, np.inf
        for g in range(centroids.shape[0]):
            d = _d2(v, centroids[g])
            if d < best_d:
                best, best_d = g, d
        return best, best_d
    best, best_d = old, _d2(v, centroids[old])
    reach = 2.0 * math.sqrt(best_d)
    for t in range(1, neighbours.shape[1]):  # old's neighbours, nearest first
        h = neighbours[old, t]
        if spacing[old, h] >= reach:
            break
        d = _d2(v, centroids[h])
        if d < best_d:
            best, best_d = h, d
    return best, best_d


@numba.njit(cache=True)
def _d2(x, y) -> float:
    total = 0.0
    for k in range(x.shape[0]):
        diff = np.float64(x[k]) - y[k]
        total += diff * diff
    return total


@numba.njit(cache=True)
def _unfile(i, cell_of, slot_of, dup_prev, dup_next, counts, cell_vecs, cell_ids) -> None:
    """Take filed or hidden codeword i out of the index (its first duplicate, if any, takes over its slot)."""
    g = cell_of[i]
    if g == HIDDEN:  # unlink from its chain
        prev, nxt = dup_prev[i], dup_next[i]
        dup_next[prev] = nxt
        if nxt >= 0:
            dup_prev[nxt] = prev
    elif dup_next[i] >= 0:  # filed with duplicates: the first becomes the filed one, same vector, same slot
        heir = dup_next[i]
        cell_ids[g, slot_of[i]] = heir
        cell_of[heir], slot_of[heir], dup_prev[heir] = g, slot_of[i], -1
    else:  # move the cell's last member into i's slot
        last, j = counts[g] - 1, slot_of[i]
        moved = cell_ids[g, last]
        cell_vecs[g, :, j] = cell_vecs[g, :, last]
        cell_ids[g, j] = moved
        slot_of[moved] = j
        counts[g] = last
    cell_of[i], dup_prev[i], dup_next[i] = UNFILED, -1, -1


@numba.njit(cache=True)
def _file(ids, rows, hints, start, centroids, spacing, neighbours, cell_of, slot_of, dup_prev, dup_next, counts,
          radius, cell_vecs, cell_ids) -> int:
    """Move codewords ids[start:] to their rows' Voronoi cells; returns where it stopped (a full cell)."""
    cap = cell_ids.shape[1]
    for n in range(start, ids.shape[0]):
        i, v = ids[n], rows[n]
        old = cell_of[i] if dup_next[i] < 0 else UNFILED  # a chain head leaves its chain behind
        g, d2 = _nearest_centroid(v, cell_of[i] if cell_of[i] >= 0 else hints[n], centroids, spacing, neighbours)
        if g != old:
            if counts[g] == cap:
                return n
            if cell_of[i] != UNFILED:  # (a chain head filed for the first time keeps its chain)
                _unfile(i, cell_of, slot_of, dup_prev, dup_next, counts, cell_vecs, cell_ids)
            cell_of[i], slot_of[i] = g, counts[g]
            cell_ids[g, counts[g]] = i
            counts[g] += 1
        cell_vecs[g, :, slot_of[i]] = v
        radius[g] = max(radius[g], math.sqrt(d2))
    return ids.shape[0]


@numba.njit(cache=True, fastmath=FAST)
def _scan(x, g, counts, cell_vecs, cell_ids, best_d2, best_i):
    """The nearer of (best_d2, best_i) and the nearest member of cell g (float32, vectorized over members)."""
    n = counts[g]
    dist = np.zeros(n, dtype=np.float32)  # a fresh array: no aliasing, so the loops vectorize
    members = cell_vecs[g]
    for k in range(x.shape[0]):
        xk, row = x[k], members[k]
        for j in range(n):
            diff = row[j] - xk
            dist[j] += diff * diff
    for j in range(n):
        if dist[j] < best_d2:
            best_d2, best_i = dist[j], cell_ids[g, j]
    return best_d2, best_i


@numba.njit(cache=True)
def _search(queries, d2, centroid_norms, spacing, neighbours, counts, radius, cell_vecs, cell_ids, out) -> None:
    """out[q] = exact nearest codeword id of queries[q], given d2[q, g] = |x - g|^2 (module docstring)."""
    bound = np.empty(d2.shape[1])  # the cells still in question and their lower bounds
    cand = np.empty(d2.shape[1], dtype=np.int64)
    for q in range(queries.shape[0]):
        x, row = queries[q], d2[q]
        h = int(np.argmin(row))
        x2 = 0.0
        for k in range(x.shape[0]):
            x2 += np.float64(x[k]) * x[k]
        best_d2, best_i = _scan(x, h, counts, cell_vecs, cell_ids, np.float32(np.inf), -1)
        r, rh = math.sqrt(best_d2), np.float64(row[h])  # r only shrinks: what fails it now fails it later
        reach = 2.0 * (math.sqrt(rh + SLACK * (2.0 * x2 + 4.0 * rh + 2.0 * centroid_norms[h] + 1e-3)) + r)
        m = 0
        for t in range(1, neighbours.shape[1]):
            g = neighbours[h, t]
            if spacing[h, g] > reach * (1.0 + SLACK):
                break
            if counts[g] == 0:
                continue
            rg = np.float64(row[g])
            slack = SLACK * (2.0 * x2 + 4.0 * rg + centroid_norms[g] + centroid_norms[h] + 1e-3)
            b = (rg - rh - slack) / (2.0 * spacing[h, g] + 1e-30)
            if b < r:
                b = max(b, math.sqrt(max(rg - slack, 0.0)) - radius[g])
            if b < r:
                bound[m], cand[m] = b, g
                m += 1
        order = np.argsort(bound[:m])  # most promising first: r falls fast
        for t in order:
            if bound[t] >= math.sqrt(best_d2):
                break
            best_d2, best_i = _scan(x, cand[t], counts, cell_vecs, cell_ids, best_d2, best_i)
        out[q] = best_i
