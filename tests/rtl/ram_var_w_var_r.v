// camd's behavioural model of Elphel's RAMB36E1 wrapper `ram_var_w_var_r` (same module name,
// parameters and ports), for co-simulating the x393 sequencers: the Xilinx primitive it wraps
// is not open. 32768 bits; the RAM itself is `camd_bram.v`.
`timescale 1ns/1ps
module ram_var_w_var_r #(
    parameter         COMMENT = "",
    parameter integer REGISTERS = 0,
    parameter integer LOG2WIDTH_WR = 6,
    parameter integer LOG2WIDTH_RD = 6,
    parameter         DUMMY = 0
) (
    input                            rclk,
    input        [14-LOG2WIDTH_RD:0] raddr,
    input                            ren,
    input                            regen,
    output [(1 << LOG2WIDTH_RD)-1:0] data_out,
    input                            wclk,
    input        [14-LOG2WIDTH_WR:0] waddr,
    input                            we,
    input                      [7:0] web,
    input  [(1 << LOG2WIDTH_WR)-1:0] data_in
);
    camd_bram #(
        .BITS(32768), .ADDR_BITS(15), .WEB_WIDTH(8), .REGISTERS(REGISTERS),
        .LOG2WIDTH_WR(LOG2WIDTH_WR), .LOG2WIDTH_RD(LOG2WIDTH_RD)
    ) ram (
        .rclk(rclk), .raddr(raddr), .ren(ren), .regen(regen), .data_out(data_out),
        .wclk(wclk), .waddr(waddr), .we(we), .web(web), .data_in(data_in)
    );
endmodule
