# One reading of a lab sensor (test-only type).
std_msgs/Header header
float64 temperature_k   # [K]
uint32 index
Channel[] channels
string note

