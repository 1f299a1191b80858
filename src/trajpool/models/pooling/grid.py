"""The 13 × 3 social tensor shared by the grid poolings (S-LSTM, CSP), filled with one scatter."""

from __future__ import annotations

import torch

from trajpool.constants import GRID_COLS, GRID_ROWS

NUM_CELLS = GRID_ROWS * GRID_COLS


def social_tensor(values: torch.Tensor, nbr_mask: torch.Tensor, nbr_cell: torch.Tensor,
                  rows_first: bool = False) -> torch.Tensor:
    """(B, K, C) per-neighbour vectors → (B, 3, 13, C) grid (col, row, channel), zeros in empty cells;
    ``rows_first``: (B, 13, 3, C) (row, col, channel), the layout CSP's row-window products read.

    One ``index_add`` over all neighbours; neighbours outside the grid or padded go to a dump row
    that is dropped. The data layer puts at most one vehicle per cell; were there two, they'd add.
    """
    b, k, c = values.shape
    valid = nbr_mask & (nbr_cell >= 0) & (nbr_cell < NUM_CELLS)
    base = torch.arange(b, device=values.device).unsqueeze(1) * NUM_CELLS
    cell = (nbr_cell % GRID_ROWS) * GRID_COLS + nbr_cell // GRID_ROWS if rows_first else nbr_cell
    idx = torch.where(valid, base + cell, b * NUM_CELLS).reshape(-1)  # (B*K,)
    flat = values.new_zeros(b * NUM_CELLS + 1, c).index_add(0, idx, values.reshape(b * k, c))
    shape = (GRID_ROWS, GRID_COLS) if rows_first else (GRID_COLS, GRID_ROWS)
    return flat[: b * NUM_CELLS].view(b, *shape, c)
