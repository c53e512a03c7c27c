# Every built-in type, fixed and variable arrays, nested messages and constants: the
# codec generator's test definition (not shipped, not sent by any node).
uint8 MODE_IDLE=0
uint8 MODE_FLY = 1  # a comment
int32 NEGATIVE=-7
float64 GAIN=0.5
string NAME=edge mpc # kept
bool FLAG=True
Header header
bool b
int8 i8
uint8 u8
int16 i16
uint16 u16
int32 i32
uint32 u32
int64 i64
uint64 u64
float32 f32
float64 f64
string s
time t
duration d
char c
byte y
uint8[] blob
uint8[4] fixed_blob
float64[36] covariance
string[] names
string[2] pair
geometry_msgs/Vector3[] vectors
geometry_msgs/Point[3] points
Nested[] nested
int32 type
