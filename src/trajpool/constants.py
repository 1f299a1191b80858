"""Units, rates and label names shared by every stage (docs/reference.md §1, §3)."""

FT = 0.3048  # metres per foot (NGSIM is in feet; trajpool is SI inside)

RAW_RATE_HZ = 10.0  # NGSIM frame rate
DOWNSAMPLE = 2  # models see every 2nd frame (5 Hz)
HIST_FRAMES = 30  # t_h: 3 s of history at 10 Hz
FUT_FRAMES = 50  # t_f: 5 s of future at 10 Hz
HIST_LEN = HIST_FRAMES // DOWNSAMPLE + 1  # 16 points: t-30 … t
FUT_LEN = FUT_FRAMES // DOWNSAMPLE  # 25 points: t+2 … t+50
MODEL_DT = DOWNSAMPLE / RAW_RATE_HZ  # 0.2 s between model steps

GRID_ROWS = 13  # 15 ft longitudinal cells centred at -90 … +90 ft
GRID_COLS = 3  # left, same, right lane
GRID_CELL_LEN = 15 * FT  # 4.572 m
GRID_HALF_LEN = 90 * FT  # 27.432 m

D_LAT = 5.49  # m, default half width |Δx| of the distance neighbourhood (1.5 lane widths of 12 ft)
D_LON = 27.432  # m, default half length |Δy| of the distance neighbourhood (90 ft, the grid's half-length)

LAT_NAMES = ("keep", "left", "right")
LON_NAMES = ("constant", "slowing", "speeding")  # Pooling Toolbox order: 1 constant, 2 slowing, 3 speeding
CLASS_NAMES = ("keep", "merge", "left", "right")
NUM_MODES = len(LAT_NAMES) * len(LON_NAMES)  # mode index = lat * 3 + lon

LANE_ROLES = ("mainline", "hov", "auxiliary", "onramp", "offramp")
