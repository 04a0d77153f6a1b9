# The evaluator's jam decision with what it was made from, on eha_fdd/jam_status: with every status
# (service.status_period_s) and on every rise of the flag, beside std_msgs/Bool eha_fdd/jam (the
# interface contract's decision), never instead of it.

uint8 STATE_WARMING_UP = 0   # not armed: the observer settling or the windows (re)filling; no jam can rise
uint8 STATE_OK = 1
uint8 STATE_SUSPECT = 2      # an indicator at or over its threshold, not the jam (AND: not every one)
uint8 STATE_JAM = 3          # the latched jam flag
uint8 STATE_STALE = 4        # no residuals from the detector for service.stale_timeout_s

std_msgs/Header header              # stamp: input stamp of the last sample decided on; frame_id "eha"
string hardware_id                  # service.hardware_id (default: the node's namespace)
uint8 state                         # STATE_*
bool latched                        # the jam flag (eha_fdd/jam)
builtin_interfaces/Time jam_stamp   # input stamp of the sample that raised the flag; zero while none
string method                       # detection.method
string[] indicator_names            # the indicators the method tests (two ANDed; cusum: its CUSUMs ORed), units in the names
float64[] indicators                # their values at the last sample, in those units (empty before it)
float64[] thresholds                # their thresholds, in the same order and units
float64 margin                      # min of indicator / threshold over the ANDed ones (max over the ORed: cusum): >= 1 when armed is a jam
uint64 samples                      # samples decided on since configure
uint64 dropped                      # samples dropped: late, duplicated or non-finite
